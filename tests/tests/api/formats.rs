//! The lab's own files end to end: one synthesized pivot recording uploaded in
//! every format (NDI CSV with and without markers, PLUS, OptiTrack, Vicon,
//! and the JSON documents), each calibrated by a `pivot_calibration` job and
//! by `trackerr pivot` to the same tip and divot; `.rom` tools over HTTP.

use serde_json::{Value, json};
use trackerr_server::cli::pivot::PivotInput;
use trackerr_tests::formats::{self, PivotRecording};
use trackerr_tests::{TestApp, error_fields, expect_problem, repo_root, spawn_app};

const TRACKER: &str = "lab-vega";
const TOOL: &str = "pivot-quad";

/// The formats of the recording: (name, query beyond `tool=`, Content-Type, body, marker session).
fn uploads(rec: &PivotRecording) -> Vec<(&'static str, String, &'static str, Vec<u8>, bool)> {
    vec![
        ("json-markers", String::new(), "application/json", rec.json_markers().to_string().into_bytes(), true),
        ("json-poses", String::new(), "application/json", rec.json_poses().to_string().into_bytes(), false),
        ("ndi-csv-poses", "&format=ndi-csv".into(), "text/csv", formats::ndi_csv(rec, false).into_bytes(), false),
        ("ndi-csv-markers", "&format=ndi-csv".into(), "text/csv", formats::ndi_csv(rec, true).into_bytes(), true),
        (
            "plus",
            "&format=plus&transform=StylusToTracker".into(),
            "application/octet-stream",
            formats::plus_mha(rec),
            false,
        ),
        (
            "plus-relative",
            "&format=plus&transform=StylusToTracker&relative_to=Reference".into(),
            "application/octet-stream",
            formats::plus_mha(rec),
            false,
        ),
        ("optitrack", "&format=optitrack".into(), "text/csv", formats::optitrack(rec, 60.0).into_bytes(), true),
        ("vicon", "&format=vicon".into(), "text/csv", formats::vicon(rec, 60.0).into_bytes(), true),
    ]
}

async fn upload(app: &TestApp, query: &str, content_type: &str, body: Vec<u8>) -> reqwest::Response {
    app.client
        .post(app.url(&format!("/api/v1/trackers/{TRACKER}/sessions?tool={TOOL}{query}")))
        .header("content-type", content_type)
        .body(body)
        .send()
        .await
        .expect("upload")
}

fn xyz(v: &Value) -> [f64; 3] {
    [0, 1, 2].map(|i| v[i].as_f64().expect("number"))
}

fn max_diff(a: [f64; 3], b: [f64; 3]) -> f64 {
    (0..3).map(|i| (a[i] - b[i]).abs()).fold(0.0, f64::max)
}

#[tokio::test]
async fn every_format_calibrates_to_the_json_tip_over_http_and_the_cli() {
    let app = spawn_app().await;
    let rec = PivotRecording::synthesize(240);
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": TRACKER})).await.status(), 201);
    assert_eq!(app.post_json("/api/v1/tools", &rec.tool_json(TOOL)).await.status(), 201);
    let dir = tempfile::tempdir().expect("tempdir");
    let tool_file = dir.path().join("tool.json");
    std::fs::write(&tool_file, rec.tool_json(TOOL).to_string()).expect("write tool");
    let mut reference: Option<([f64; 3], [f64; 3])> = None;
    for (name, query, content_type, body, markers) in uploads(&rec) {
        let r = upload(&app, &query, content_type, body.clone()).await;
        let status = r.status();
        let session: Value = r.json().await.expect("json");
        assert_eq!(status, 201, "{name}: {session}");
        assert_eq!(session["kind"], if markers { "markers" } else { "poses" }, "{name}");
        assert_eq!(session["frames"], rec.len(), "{name}: every frame kept");
        if name.starts_with("ndi-csv") {
            let rms = &session["stats"]["tracker_rms"];
            assert_eq!((rms["min"].as_f64(), rms["max"].as_f64()), (Some(0.1), Some(0.25)), "{name}: {session}");
            assert_eq!(rms["count"], rec.len());
        }
        let (_, result) = app.run_job("pivot_calibration", json!({"session": session["id"]})).await;
        let (tip, divot) = (xyz(&result["tip"]), xyz(&result["divot"]));
        // The recording is noise free: every format gives the true tip and
        // divot up to the rounding of its numbers (shortest round-trip decimals;
        // a quaternion adds a few ulps to the rotation).
        assert!(max_diff(tip, rec.tip) < 1e-8, "{name}: tip {tip:?}, true {:?}", rec.tip);
        assert!(max_diff(divot, rec.divot) < 1e-8, "{name}: divot {divot:?}, true {:?}", rec.divot);
        match reference {
            None => reference = Some((tip, divot)),
            Some((t, d)) => {
                assert!(max_diff(tip, t) < 1e-9 && max_diff(divot, d) < 1e-9, "{name} differs from JSON markers")
            }
        }
        // The command line reads the same file to the same figures.
        let ext = match name {
            n if n.starts_with("json") => "json",
            n if n.starts_with("plus") => "mha",
            _ => "csv",
        };
        let file = dir.path().join(format!("{name}.{ext}"));
        std::fs::write(&file, &body).expect("write");
        let mut options = trackerr_server::import::Options::default();
        if name.starts_with("plus") {
            options.transform = Some("StylusToTracker".into());
        }
        if name == "plus-relative" {
            options.relative_to = Some("Reference".into());
        }
        let input = PivotInput { tool: Some(&tool_file), options, json: true, ..PivotInput::new(&file) };
        let cli: Value = serde_json::from_str(&trackerr_server::cli::pivot::run(&input).expect("cli")).expect("json");
        assert!(max_diff(xyz(&cli["tip"]), tip) < 1e-12, "{name}: CLI tip {} against {tip:?}", cli["tip"]);
        assert!(max_diff(xyz(&cli["divot"]), divot) < 1e-12, "{name}: CLI divot");
    }
}

#[tokio::test]
async fn format_options_are_refused_where_they_do_not_apply() {
    let app = spawn_app().await;
    let rec = PivotRecording::synthesize(20);
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": TRACKER})).await.status(), 201);
    assert_eq!(app.post_json("/api/v1/tools", &rec.tool_json(TOOL)).await.status(), 201);
    let json_body = rec.json_poses().to_string().into_bytes();
    for (query, field) in [
        ("&transform=StylusToTracker", "transform"),
        ("&relative_to=Reference", "relative_to"),
        ("&ndi_tool=0A", "ndi_tool"),
        ("&columns=1,2,3", "columns"),
    ] {
        let r = upload(&app, query, "application/json", json_body.clone()).await;
        let problem = expect_problem(r, 422).await;
        assert_eq!(error_fields(&problem), [field], "{query}: {problem}");
    }
    // PLUS needs the transform; the 422 lists the names found.
    let r = upload(&app, "&format=plus", "application/octet-stream", formats::plus_mha(&rec)).await;
    let problem = expect_problem(r, 422).await;
    assert_eq!(error_fields(&problem), ["transform"], "{problem}");
    let detail = problem["detail"].as_str().unwrap_or_default();
    assert!(detail.contains("StylusToTracker") && detail.contains("ReferenceToTracker"), "{detail}");
    // A CSV format sent as octet-stream is 415 naming the Content-Type.
    let r = upload(&app, "&format=vicon", "application/octet-stream", formats::vicon(&rec, 60.0).into_bytes()).await;
    let problem = expect_problem(r, 415).await;
    assert_eq!(error_fields(&problem), ["Content-Type"], "{problem}");
    assert_eq!(app.session_count(TRACKER).await, 0, "nothing stored");
}

async fn post_rom(app: &TestApp, query: &str, content_type: &str, body: Vec<u8>) -> reqwest::Response {
    app.client
        .post(app.url(&format!("/api/v1/tools?{query}")))
        .header("content-type", content_type)
        .body(body)
        .send()
        .await
        .expect("post")
}

#[tokio::test]
async fn rom_tools_over_http() {
    let app = spawn_app().await;
    let stylus = std::fs::read(repo_root().join("testdata/ndi-rom/8700340.rom")).expect("rom");
    let r = post_rom(&app, "format=rom&name=ndi-stylus", "application/octet-stream", stylus.clone()).await;
    assert_eq!(r.status(), 201);
    let tool: Value = r.json().await.expect("json");
    assert_eq!(tool, app.get("/api/v1/tools/ndi-stylus").await.json::<Value>().await.expect("json"));
    let positions: Vec<[f64; 3]> =
        tool["markers"].as_array().expect("markers").iter().map(|m| xyz(&m["position"])).collect();
    assert_eq!(positions, [[0.0, 0.0, 0.0], [0.0, 0.0, 50.0], [0.0, 25.0, 100.0], [0.0, -25.0, 135.0]]);
    assert!(
        tool["markers"].as_array().expect("markers").iter().all(|m| m["normal"] == json!([1.0, 0.0, 0.0])),
        "{tool}"
    );
    assert_eq!(tool["max_marker_angle_deg"], 90.0);
    assert_eq!(tool["ndi"]["min_markers"], 4);
    assert!((tool["ndi"]["max_error_mm"].as_f64().expect("max error") - 0.75).abs() < 1e-6, "{tool}");

    // The collinear NDI tool cannot register: 422, nothing stored.
    let collinear = std::fs::read(repo_root().join("testdata/ndi-rom/8700248.rom")).expect("rom");
    let r = post_rom(&app, "format=rom&name=collinear", "application/octet-stream", collinear).await;
    expect_problem(r, 422).await;
    assert_eq!(app.get("/api/v1/tools/collinear").await.status(), 404);

    // A flipped byte fails the checksum, naming its offset.
    let mut damaged = stylus.clone();
    damaged[100] ^= 0x40;
    let r = post_rom(&app, "format=rom&name=damaged", "application/octet-stream", damaged).await;
    let problem = expect_problem(r, 422).await;
    assert_eq!(error_fields(&problem), ["byte 4"], "{problem}");

    // The name is required, the Content-Type must be octet-stream, the name unique.
    let r = post_rom(&app, "format=rom", "application/octet-stream", stylus.clone()).await;
    assert_eq!(error_fields(&expect_problem(r, 400).await), ["name"]);
    let r = post_rom(&app, "format=rom&name=x", "application/json", stylus.clone()).await;
    expect_problem(r, 415).await;
    let r = post_rom(&app, "format=xml&name=x", "application/octet-stream", stylus.clone()).await;
    expect_problem(r, 415).await;
    let r = post_rom(&app, "format=rom&name=ndi-stylus", "application/octet-stream", stylus).await;
    expect_problem(r, 409).await;
}

/// A tool's maximum marker angle (here the NDI reference 8700302's geometry,
/// normals along +z, given a tip and a 30° limit) hides markers in a
/// synthesized pivot sweep that the same tool without the limit shows.
#[tokio::test]
async fn maximum_marker_angle_hides_markers_in_synthesis() {
    let app = spawn_app().await;
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": TRACKER})).await.status(), 201);
    let rom = std::fs::read(repo_root().join("testdata/ndi-rom/8700302.rom")).expect("rom");
    let r = post_rom(&app, "format=rom&name=ndi-302", "application/octet-stream", rom).await;
    let mut tool: Value = r.json().await.expect("json");
    assert_eq!(tool["max_marker_angle_deg"], 90.0);
    tool["tip"] = json!([-60.0, 0.0, -120.0]);
    tool["name"] = json!("limited");
    tool["max_marker_angle_deg"] = json!(30.0);
    assert_eq!(app.post_json("/api/v1/tools", &tool).await.status(), 201);
    tool["name"] = json!("unlimited");
    tool.as_object_mut().expect("object").remove("max_marker_angle_deg");
    assert_eq!(app.post_json("/api/v1/tools", &tool).await.status(), 201);
    let params = |tool: &str, cone: Value| {
        json!({"tracker": TRACKER, "tool": tool, "truth": {"builtin": "paper-table3"},
               "motion": {"kind": "pivot", "frames": 600}, "visibility_cone_deg": cone, "seed": 3})
    };
    let (_, unlimited) = app.run_job("synthesize_session", params("unlimited", json!(70.0))).await;
    assert_eq!(unlimited["visibility_cone_deg"], 70.0);
    let (_, limited) = app.run_job("synthesize_session", params("limited", json!(70.0))).await;
    assert_eq!(limited["visibility_cone_deg"], 30.0, "the tool's limit is the smaller: {limited}");
    let (_, no_cone) = app.run_job("synthesize_session", params("limited", Value::Null)).await;
    assert_eq!(no_cone["visibility_cone_deg"], 30.0, "the tool's limit applies without a requested cone");
    let (_, narrower) = app.run_job("synthesize_session", params("limited", json!(20.0))).await;
    assert_eq!(narrower["visibility_cone_deg"], 20.0);
    let seen = |r: &Value| r["seen_fraction"].as_f64().expect("seen");
    assert_eq!(seen(&limited), seen(&no_cone), "same cone, same seed");
    assert!(seen(&narrower) < seen(&limited) && seen(&limited) < seen(&unlimited), "{narrower} {limited} {unlimited}");
    assert!(seen(&limited) > 0.0);
}
