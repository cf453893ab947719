//! Job kinds registered once (docs/api.md, "Jobs"). A kind is a type
//! implementing [`JobKind`]: typed params in (with their schema), a typed
//! output out, `validate` before queuing, `estimate` for the compute budget,
//! `run` on a worker. [`REGISTRY`] lists every kind; the dispatch of `POST
//! /jobs` and of the workers, the list of kind names, and the OpenAPI union
//! of params and results all come from it, and the web client's list of
//! kinds is generated from that OpenAPI document.
//!
//! Adding a kind: one module under `jobs/kinds/` with a `JobKind`
//! implementation, one line in [`REGISTRY`], and in the web client the view
//! of its result.

use super::budget::Estimate;
use super::kinds::{
    fit_error_model, pivot_calibration, reference_body, reproduce_paper, simulate_calibration, simulate_laparoscope,
    simulate_visibility, spin_calibration, synthesize_session, validate_estimation,
};
use super::{Failure, JobContext};
use crate::services::Error;
use crate::store::Db;
use async_trait::async_trait;
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::Value;
use std::borrow::Cow;
use std::marker::PhantomData;
use utoipa::openapi::{RefOr, Schema};
use utoipa::{PartialSchema, ToSchema};

/// One job kind: what `POST /jobs` accepts as `{"kind": NAME, "params": …}`
/// and what a worker runs.
#[async_trait]
pub trait JobKind: Send + Sync + 'static {
    /// The `kind` of a job.
    const NAME: &'static str;
    /// Whether `params` may be omitted (every field has a default).
    const PARAMS_OPTIONAL: bool = false;
    /// The params: `deny_unknown_fields`, defaults filled in by serde.
    type Params: DeserializeOwned + Serialize + ToSchema + Send + Sync + 'static;
    /// The result stored when the job succeeds.
    type Output: Serialize + ToSchema + Send + 'static;

    /// Checks `params` before the job is queued: 404 for a session, tool,
    /// tracker or model that does not exist, 422 for what cannot run (the
    /// bounds of docs/api.md); returns the params as stored and given to
    /// [`JobKind::run`], with every default filled in, so that a re-run
    /// after an interruption computes exactly the same thing.
    async fn validate(params: Self::Params, db: &Db) -> Result<Self::Params, Error>;

    /// Schemas that hand-written parts of the params' schema (`schema_with`)
    /// refer to, which `Params::schemas` cannot see.
    fn referenced_schemas(_out: &mut Vec<(String, RefOr<Schema>)>) {}

    /// The seed of a kind with randomness.
    fn seed(_params: &Self::Params) -> Option<u64> {
        None
    }

    /// The compute estimate of validated params (docs/reliability.md, "Job
    /// queue bounds"); `None` for kinds bounded by their stored inputs.
    async fn estimate(_params: &Self::Params, _db: &Db) -> Result<Option<Estimate>, Error> {
        Ok(None)
    }

    /// Runs the job: loads what it needs, calls core on rayon
    /// ([`JobContext::compute`]), stores what it creates. No mathematics here.
    async fn run(ctx: &JobContext, params: Self::Params) -> Result<Self::Output, Failure>;
}

/// Params checked and normalised by a kind's `validate`.
#[derive(Debug, Clone, PartialEq)]
pub struct Validated {
    /// The params with defaults filled in (stored, and given to `run`).
    pub params: Value,
    /// The seed, for kinds with randomness.
    pub seed: Option<u64>,
}

/// A schema and its name, for the OpenAPI document.
pub type NamedSchema = (Cow<'static, str>, RefOr<Schema>);

/// A registered kind, its types erased (what [`REGISTRY`] holds).
#[async_trait]
pub trait AnyKind: Send + Sync {
    /// [`JobKind::NAME`].
    fn name(&self) -> &'static str;
    /// [`JobKind::PARAMS_OPTIONAL`].
    fn params_optional(&self) -> bool;
    /// The schema of the params.
    fn params_schema(&self) -> NamedSchema;
    /// The schema of the output.
    fn output_schema(&self) -> NamedSchema;
    /// Every schema the params and the output refer to.
    fn schemas(&self, out: &mut Vec<(String, RefOr<Schema>)>);
    /// Parses (400 naming `params.<field>`) and validates `params`.
    async fn validate(&self, params: Value, db: &Db) -> Result<Validated, Error>;
    /// The estimate of validated `params`.
    async fn estimate(&self, params: &Value, db: &Db) -> Result<Option<Estimate>, Error>;
    /// Runs a claimed job with its stored params; the output as JSON.
    async fn run(&self, ctx: &JobContext, params: Value) -> Result<Value, Failure>;
}

/// The type-erased form of the kind `K`.
pub struct Registered<K>(PhantomData<fn() -> K>);

impl<K> Registered<K> {
    const NEW: Self = Self(PhantomData);
}

/// Stored params of `kind` (they were validated: a failure is a bug).
fn stored<T: DeserializeOwned>(params: Value, kind: &str) -> Result<T, Failure> {
    serde_json::from_value(params).map_err(|e| Failure::failed("invalid stored params", format!("{kind}: {e}")))
}

#[async_trait]
impl<K: JobKind> AnyKind for Registered<K> {
    fn name(&self) -> &'static str {
        K::NAME
    }

    fn params_optional(&self) -> bool {
        K::PARAMS_OPTIONAL
    }

    fn params_schema(&self) -> NamedSchema {
        (K::Params::name(), K::Params::schema())
    }

    fn output_schema(&self) -> NamedSchema {
        (K::Output::name(), K::Output::schema())
    }

    fn schemas(&self, out: &mut Vec<(String, RefOr<Schema>)>) {
        for (name, schema) in [self.params_schema(), self.output_schema()] {
            out.push((name.into_owned(), schema));
        }
        K::Params::schemas(out);
        K::Output::schemas(out);
        K::referenced_schemas(out);
    }

    async fn validate(&self, params: Value, db: &Db) -> Result<Validated, Error> {
        if !params.is_object() {
            return Err(Error::malformed("params", "must be a JSON object"));
        }
        let parsed: K::Params = crate::services::json::from_json_value(params, "params")?;
        let checked = K::validate(parsed, db).await?;
        let seed = K::seed(&checked);
        Ok(Validated { params: serde_json::to_value(&checked).map_err(Error::internal)?, seed })
    }

    async fn estimate(&self, params: &Value, db: &Db) -> Result<Option<Estimate>, Error> {
        let p: K::Params = serde_json::from_value(params.clone())
            .map_err(|e| Error::internal(format!("validated {} params do not parse: {e}", K::NAME)))?;
        K::estimate(&p, db).await
    }

    async fn run(&self, ctx: &JobContext, params: Value) -> Result<Value, Failure> {
        let output = K::run(ctx, stored(params, K::NAME)?).await?;
        serde_json::to_value(output).map_err(|e| Failure::failed("internal error", e.to_string()))
    }
}

/// Every job kind, in the order they are documented.
pub static REGISTRY: &[&dyn AnyKind] = &[
    &Registered::<pivot_calibration::PivotCalibration>::NEW,
    &Registered::<spin_calibration::SpinCalibration>::NEW,
    &Registered::<reference_body::ReferenceBody>::NEW,
    &Registered::<fit_error_model::FitErrorModel>::NEW,
    &Registered::<synthesize_session::SynthesizeSession>::NEW,
    &Registered::<simulate_calibration::SimulateCalibration>::NEW,
    &Registered::<simulate_visibility::SimulateVisibility>::NEW,
    &Registered::<simulate_laparoscope::SimulateLaparoscope>::NEW,
    &Registered::<validate_estimation::ValidateEstimation>::NEW,
    &Registered::<reproduce_paper::ReproducePaper>::NEW,
];

/// The kind named `name`, if this server runs it.
pub fn kind(name: &str) -> Option<&'static dyn AnyKind> {
    REGISTRY.iter().copied().find(|k| k.name() == name)
}

/// The names of every kind, in [`REGISTRY`] order.
pub fn names() -> Vec<&'static str> {
    REGISTRY.iter().map(|k| k.name()).collect()
}

/// Checks `params` of `kind` before the job is queued (422 on `kind` for an unknown one).
pub async fn validate(kind_name: &str, params: Value, db: &Db) -> Result<Validated, Error> {
    let k = kind(kind_name).ok_or_else(|| {
        Error::field("kind", format!("unknown job kind {kind_name:?}; known: {}", names().join(", ")))
    })?;
    k.validate(params, db).await
}

/// Runs a claimed job of `kind` with its stored (normalised) params.
pub async fn run(kind_name: &str, ctx: &JobContext, params: Value) -> Result<Value, Failure> {
    match kind(kind_name) {
        Some(k) => k.run(ctx, params).await,
        None => Err(Failure::failed("unknown job kind", format!("this server does not run {kind_name:?} jobs"))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::jobs::{Caps, Inserted};
    use serde_json::json;
    use std::collections::BTreeSet;
    use std::time::Duration;
    use trackerr_api::job::{JobStatus, SynthesizeSessionResult};
    use trackerr_api::tracker::NewTracker;

    /// A job kind runs with a store and the registry alone: no router, no
    /// listener. Validation fills in the defaults it stores; the runner's
    /// single step runs the job; what it reports is what it stored.
    #[tokio::test]
    async fn a_kind_runs_without_an_http_server() {
        let dir = tempfile::tempdir().unwrap();
        let db = crate::store::open(&dir.path().join("t.db"), true).await.unwrap();
        db.insert_builtin_tools().await.unwrap();
        db.create_tracker(&NewTracker { name: "trk".into(), ..NewTracker::default() }).await.unwrap();
        let params = json!({"tracker": "trk", "tool": "standard-pointer", "truth": {"builtin": "paper-table3"},
                            "motion": {"kind": "pivot", "frames": 12}});

        let unknown = validate("no_such_kind", params.clone(), &db).await.unwrap_err();
        assert!(matches!(&unknown, Error::Validation(f) if f.len() == 1 && f[0].field == "kind"), "{unknown:?}");
        let checked = validate("synthesize_session", params, &db).await.unwrap();
        assert_eq!(checked.seed, Some(0), "the default seed is filled in");
        assert_eq!(checked.params["seed"], 0);

        let caps = Caps { per_caller: 10, total: 10 };
        let id = match db.submit("synthesize_session", &checked.params, checked.seed.map(|s| s as i64), "t", caps).await
        {
            Ok(Inserted::Queued(row)) => row.id,
            other => panic!("not queued: {other:?}"),
        };
        let (_stop, shutdown) = tokio::sync::watch::channel(false);
        let owner = "test-worker";
        let mut changes = db.changes();
        assert!(super::super::runner::try_execute(&db, owner, Duration::from_secs(60), &shutdown).await.unwrap());
        assert!(!super::super::runner::try_execute(&db, owner, Duration::from_secs(60), &shutdown).await.unwrap());
        // The claim and the result were told to the job's followers (its event streams).
        let told: Vec<i64> = std::iter::from_fn(|| changes.try_recv().ok()).collect();
        assert!(told.len() >= 2 && told.iter().all(|&j| j == id), "{told:?}");

        let row = db.job(id).await.unwrap().unwrap();
        assert_eq!(row.status().unwrap(), JobStatus::Succeeded, "{:?}", row.error);
        let result: SynthesizeSessionResult = serde_json::from_str(row.result.as_deref().unwrap()).unwrap();
        assert_eq!(result.frames, 12);
        let session = db.load_session(result.session).await.unwrap();
        assert_eq!(session.meta.frame_count, 12, "the stored session is the one reported");
        assert_eq!(session.meta.tool, "standard-pointer");
    }

    #[test]
    fn every_kind_is_registered_once_with_distinct_schemas() {
        let names: BTreeSet<&str> = REGISTRY.iter().map(|k| k.name()).collect();
        assert_eq!(names.len(), REGISTRY.len(), "a kind is registered twice");
        let params: BTreeSet<String> = REGISTRY.iter().map(|k| k.params_schema().0.into_owned()).collect();
        assert_eq!(params.len(), REGISTRY.len(), "two kinds share a params schema name");
        let outputs: BTreeSet<String> = REGISTRY.iter().map(|k| k.output_schema().0.into_owned()).collect();
        assert_eq!(outputs.len(), REGISTRY.len(), "two kinds share an output schema name");
    }
}
