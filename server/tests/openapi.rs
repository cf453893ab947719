//! Golden test: the committed `docs/openapi.json` must equal the spec the
//! code generates. Regenerate with
//! `UPDATE_OPENAPI=1 cargo test -p trackerr-server --test openapi`.

use std::path::Path;

#[test]
fn committed_openapi_matches_the_generated_one() {
    let path = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/openapi.json"));
    let generated = trackerr_server::http::openapi().to_pretty_json().expect("the spec serialises") + "\n";
    if std::env::var_os("UPDATE_OPENAPI").is_some() {
        std::fs::write(path, &generated).expect("writing docs/openapi.json");
        return;
    }
    let committed = std::fs::read_to_string(path).unwrap_or_default();
    assert!(
        committed == generated,
        "docs/openapi.json is out of date with the routes; regenerate it with\n\n    \
         UPDATE_OPENAPI=1 cargo test -p trackerr-server --test openapi\n\nand commit the result"
    );
}

#[test]
fn spec_is_openapi_3_1_with_problem_schemas() {
    let spec = serde_json::to_value(trackerr_server::http::openapi()).unwrap();
    assert_eq!(spec["openapi"], "3.1.0");
    for schema in ["Problem", "FieldError", "Tracker", "NewTracker", "ToolSpec", "MarkerSpec"] {
        assert!(spec["components"]["schemas"].get(schema).is_some(), "schema {schema} missing");
    }
}
