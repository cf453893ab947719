//! Stored tools as geometry (docs/api.md, "Tools"; docs/method.md §2).

use super::Error;
use crate::store::Db;
use trackerr_api::tool::ToolSpec;
use trackerr_core::tool::Tool;

/// The stored tool `name`, parsed and converted to the core's [`Tool`]:
/// [`Error::NotFound`] when unknown, [`Error::Unprocessable`] when its stored
/// JSON no longer converts (stored before a bound it breaks). Every caller —
/// an upload, a real-time request, a job's validation and its run — gets
/// this same answer.
pub async fn load(db: &Db, name: &str) -> Result<(ToolSpec, Tool), Error> {
    let spec = db.tool_spec(name).await?.ok_or_else(|| Error::not_found("tool", name))?;
    let tool = spec.to_core().map_err(|errors| {
        Error::Unprocessable(format!(
            "stored tool {name:?} is unusable: {}",
            errors.iter().map(ToString::to_string).collect::<Vec<_>>().join("; ")
        ))
    })?;
    Ok((spec, tool))
}
