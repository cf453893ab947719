//! `/api/v1/.../sessions`: uploads in every format, statistics, exact frame
//! download, validation failures (nothing partial stored) and deletion.
#![allow(clippy::excessive_precision)] // decimals that do not round-trip short, on purpose

use serde_json::{Value, json};
use trackerr_tests::{TestApp, error_fields, expect_problem, n3d, read_json, repo_root, spawn_app, spawn_app_with};

const TRACKER: &str = "certus-1";

/// A 4-marker tool with normals (so θ and φ are reported).
fn quad() -> Value {
    json!({
        "name": "quad",
        "units": "mm",
        "markers": [
            {"id": "A", "position": [-30, 40, 0], "normal": [0, 0, 1]},
            {"id": "B", "position": [30, 40, 0], "normal": [0, 0, 1]},
            {"id": "C", "position": [-20, 0, 0], "normal": [0, 0, 1]},
            {"id": "D", "position": [10, -40, 0], "normal": [0, 0, 1]}
        ]
    })
}

async fn setup_with(app: TestApp) -> TestApp {
    let r = app.post_json("/api/v1/trackers", &json!({"name": TRACKER})).await;
    assert_eq!(r.status(), 201);
    let r = app.post_json("/api/v1/tools", &quad()).await;
    assert_eq!(r.status(), 201);
    app
}

async fn setup() -> TestApp {
    setup_with(spawn_app().await).await
}

async fn upload(app: &TestApp, query: &str, content_type: &str, body: impl Into<reqwest::Body>) -> reqwest::Response {
    app.client
        .post(app.url(&format!("/api/v1/trackers/{TRACKER}/sessions?{query}")))
        .header("content-type", content_type)
        .body(body)
        .send()
        .await
        .expect("upload")
}

/// Uploads and expects 201; returns the session JSON.
async fn upload_ok(app: &TestApp, query: &str, content_type: &str, body: impl Into<reqwest::Body>) -> Value {
    let r = upload(app, query, content_type, body).await;
    let status = r.status();
    let location = r.headers().get("location").map(|v| v.to_str().unwrap().to_string());
    let session: Value = r.json().await.unwrap();
    assert_eq!(status, 201, "{session}");
    let id = session["id"].as_i64().unwrap();
    assert_eq!(location.as_deref(), Some(format!("/api/v1/sessions/{id}").as_str()));
    assert_eq!(session["tracker"], TRACKER);
    assert_eq!(session["sha256"].as_str().unwrap().len(), 64);
    let again: Value = app.get(&format!("/api/v1/sessions/{id}")).await.json().await.unwrap();
    assert_eq!(again, session);
    session
}

async fn frames_of(app: &TestApp, session: &Value) -> Value {
    let r = app.get(&format!("/api/v1/sessions/{}/frames", session["id"])).await;
    assert_eq!(r.status(), 200);
    assert!(r.headers()["content-type"].to_str().unwrap().starts_with("application/json"));
    r.json().await.unwrap()
}

/// Asserts that `a` and `b` have the same structure and bit-identical numbers
/// (integers and floats compared as f64, so `1` equals `1.0`).
fn assert_same(a: &Value, b: &Value, path: &str) {
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert_eq!(x.to_bits(), y.to_bits(), "{path}: {x} != {y}");
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{path}: lengths");
            for (k, (x, y)) in x.iter().zip(y).enumerate() {
                assert_same(x, y, &format!("{path}[{k}]"));
            }
        }
        (Value::Object(x), Value::Object(y)) => {
            let (kx, ky): (Vec<_>, Vec<_>) = (x.keys().collect(), y.keys().collect());
            let mut kx = kx;
            let mut ky = ky;
            kx.sort();
            ky.sort();
            assert_eq!(kx, ky, "{path}: keys");
            for (k, v) in x {
                assert_same(v, &y[k], &format!("{path}.{k}"));
            }
        }
        _ => assert_eq!(a, b, "{path}"),
    }
}

fn assert_stat_sane(stat: &Value, what: &str) {
    let (min, max, mean) =
        (stat["min"].as_f64().unwrap(), stat["max"].as_f64().unwrap(), stat["mean"].as_f64().unwrap());
    assert!(min <= mean && mean <= max, "{what}: {stat}");
    assert!(stat["count"].as_u64().unwrap() >= 1, "{what}: {stat}");
}

/// Marker positions of the quad tool translated by `(dx, dy, dz)`.
fn quad_at(d: [f64; 3]) -> Vec<[f64; 3]> {
    [[-30.0, 40.0, 0.0], [30.0, 40.0, 0.0], [-20.0, 0.0, 0.0], [10.0, -40.0, 0.0]]
        .iter()
        .map(|p| [p[0] + d[0], p[1] + d[1], p[2] + d[2]])
        .collect()
}

#[tokio::test]
async fn json_markers_round_trip_exactly() {
    let app = setup().await;
    let p0 = quad_at([0.1, 1e-300, -2200.0]);
    let p1 = quad_at([123456.789012345678, 0.2, -2200.3]);
    let doc = json!({
        "kind": "markers", "frame_rate_hz": 30.0, "markers": ["C", "A", "B", "D"],
        "frames": [
            {"t": 0.0, "positions": [p0[2], p0[0], p0[1], p0[3]]},
            {"t": 0.1, "positions": [p1[2], null, p1[1], p1[3]]},
            {"t": 0.2, "positions": [null, null, null, [1e-300, -0.0, 5e-324]]}
        ]
    });
    let session = upload_ok(&app, "tool=quad", "application/json", doc.to_string()).await;
    assert_eq!(session["kind"], "markers");
    assert_eq!(session["format"], "json");
    assert_eq!((session["frames"].as_u64(), session["markers"].as_u64()), (Some(3), Some(4)));
    assert_eq!(session["frame_rate_hz"], 30.0);
    assert_eq!(session["seen_fraction"], 8.0 / 12.0);
    assert_eq!(session["marker_ids"], json!(["A", "B", "C", "D"]));
    assert_eq!(session["ignored_labels"], json!([]));
    let stats = &session["stats"];
    for q in ["x", "y", "z", "theta", "phi", "speed"] {
        assert_stat_sane(&stats[q], q);
    }
    assert_eq!(stats["x"]["count"], 8);
    assert_eq!(stats["x"]["max"], 123456.789012345678 + 30.0);
    // A frame translated (no rotation): θ = φ = 0.
    assert!(stats["theta"]["max"].as_f64().unwrap().abs() < 1e-9);
    // The download is in tool order: re-order the upload to compare.
    let frames = frames_of(&app, &session).await;
    let expected = json!({
        "kind": "markers", "frame_rate_hz": 30.0, "markers": ["A", "B", "C", "D"],
        "frames": [
            {"t": 0.0, "positions": [p0[0], p0[1], p0[2], p0[3]]},
            {"t": 0.1, "positions": [null, p1[1], p1[2], p1[3]]},
            {"t": 0.2, "positions": [null, null, null, [1e-300, -0.0, 5e-324]]}
        ]
    });
    assert_same(&frames, &expected, "$");
    // The download is itself a valid upload with the same content.
    let again = upload_ok(&app, "tool=quad", "application/json", frames.to_string()).await;
    assert_eq!(again["stats"], session["stats"]);
    assert_same(&frames_of(&app, &again).await, &expected, "$");
    assert_eq!(app.session_count(TRACKER).await, 2);
}

#[tokio::test]
async fn json_poses_keep_all_sixteen_values() {
    let app = setup().await;
    let c = 0.5f64.sqrt();
    let doc = json!({
        "kind": "poses",
        "frames": [
            {"t": 0.0, "matrix": [[1, 0, 0, 0.1], [0, 1, 0, 1e-300], [0, 0, 1, 123456.789012345678], [0, 0, 0, 1]]},
            {"t": 0.033, "matrix": [[c, -c, 0, -805.285123456789], [c, c, 0, 2.5], [0, 0, 1, -2200.0], [1e-10, -0.0, 0, 1]]}
        ]
    });
    let session = upload_ok(&app, "tool=quad&frame_rate_hz=30.5", "application/json", doc.to_string()).await;
    assert_eq!(session["kind"], "poses");
    assert_eq!((session["frames"].as_u64(), session["markers"].as_u64()), (Some(2), Some(0)));
    assert_eq!(session["seen_fraction"], Value::Null);
    assert_eq!(session["frame_rate_hz"], 30.5);
    // Pose sessions: statistics of the tool's markers placed by the poses.
    assert_eq!(session["stats"]["x"]["count"], 8);
    assert_stat_sane(&session["stats"]["speed"], "speed");
    let frames = frames_of(&app, &session).await;
    let mut expected = doc.clone();
    expected["frame_rate_hz"] = json!(30.5);
    assert_same(&frames, &expected, "$");
}

#[tokio::test]
async fn csv_formats() {
    let app = setup().await;
    // csv-long: marker D missing in frame 1.
    let long = "frame,time,marker,x,y,z\n\
                0,0.0,A,0.1,40,-2200\n0,0.0,B,30,40,-2200\n0,0.0,C,-20,1e-300,-2200\n0,0.0,D,10,-40,-2200\n\
                1,0.1,A,-29.9,40,-2200.5\n1,0.1,B,30.1,40,-2200.5\n1,0.1,C,-19.9,0,123456.789012345678\n";
    let session = upload_ok(&app, "tool=quad&format=csv-long", "text/csv", long).await;
    assert_eq!((session["format"].as_str(), session["frames"].as_u64()), (Some("csv-long"), Some(2)));
    assert_eq!(session["seen_fraction"], 7.0 / 8.0);
    assert_eq!(session["frame_rate_hz"], Value::Null);
    let frames = frames_of(&app, &session).await;
    assert_same(
        &frames["frames"],
        &json!([
            {"t": 0.0, "positions": [[0.1, 40, -2200], [30, 40, -2200], [-20, 1e-300, -2200], [10, -40, -2200]]},
            {"t": 0.1, "positions": [[-29.9, 40, -2200.5], [30.1, 40, -2200.5], [-19.9, 0, 123456.789012345678], null]}
        ]),
        "frames",
    );
    // csv-wide: empty cells are a marker not seen; columns in any order.
    let wide = "frame,time,B_x,B_y,B_z,A_x,A_y,A_z,C_x,C_y,C_z,D_x,D_y,D_z\n\
                0,0,30,40,-2200,-30,40,-2200,-20,0,-2200,10,-40,-2200\n\
                1,0.0333,,,,-29.5,40.25,-2199.9,-19.5,0.25,-2199.9,10.5,-39.75,-2199.9\n";
    let session = upload_ok(&app, "tool=quad&format=csv-wide&frame_rate_hz=30", "text/csv; charset=utf-8", wide).await;
    assert_eq!((session["frames"].as_u64(), session["frame_rate_hz"].as_f64()), (Some(2), Some(30.0)));
    let frames = frames_of(&app, &session).await;
    assert_same(
        &frames["frames"][1],
        &json!({"t": 0.0333, "positions": [[-29.5, 40.25, -2199.9], null, [-19.5, 0.25, -2199.9], [10.5, -39.75, -2199.9]]}),
        "frames[1]",
    );
    assert_stat_sane(&session["stats"]["speed"], "speed");
    // csv-poses.
    let poses = "frame,time,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,m32,m33\n\
                 0,0.0,1,0,0,0.1,0,0,-1,-805.285123456789,0,1,0,3,0,0,0,1\n\
                 1,0.033,1,0,0,1,0,1,0,2,0,0,1,1e-300,0,0,1e-10,1\n";
    let session = upload_ok(&app, "tool=quad&format=csv-poses", "text/csv", poses).await;
    assert_eq!((session["kind"].as_str(), session["frames"].as_u64()), (Some("poses"), Some(2)));
    let frames = frames_of(&app, &session).await;
    assert_same(
        &frames,
        &json!({"kind": "poses", "frames": [
            {"t": 0.0, "matrix": [[1, 0, 0, 0.1], [0, 0, -1, -805.285123456789], [0, 1, 0, 3], [0, 0, 0, 1]]},
            {"t": 0.033, "matrix": [[1, 0, 0, 1], [0, 1, 0, 2], [0, 0, 1, 1e-300], [0, 0, 1e-10, 1]]}
        ]}),
        "$",
    );
    assert_eq!(app.session_count(TRACKER).await, 3);
}

#[tokio::test]
async fn c3d_with_the_probe_tool() {
    let app = setup().await;
    let probe = read_json("testdata/optotrak-probe/probe-tool.json");
    assert_eq!(app.post_json("/api/v1/tools", &probe).await.status(), 201);
    let bytes = std::fs::read(repo_root().join("testdata/optotrak-probe/probing_acromion.c3d")).unwrap();
    let session =
        upload_ok(&app, "tool=optotrak-6-marker-probe&format=c3d", "application/octet-stream", bytes.clone()).await;
    assert_eq!((session["format"].as_str(), session["kind"].as_str()), (Some("c3d"), Some("markers")));
    assert_eq!((session["frames"].as_u64(), session["markers"].as_u64()), (Some(140), Some(6)));
    let rate = session["frame_rate_hz"].as_f64().unwrap();
    assert!((60.0..80.0).contains(&rate), "{rate}");
    let ignored = session["ignored_labels"].as_array().unwrap();
    assert_eq!(ignored.len(), 41 - 6, "{ignored:?}");
    assert!(ignored.iter().all(|l| !l.as_str().unwrap().starts_with("Probe")));
    assert!(session["seen_fraction"].as_f64().unwrap() > 0.5);
    let stats = &session["stats"];
    for q in ["x", "y", "z", "speed"] {
        assert_stat_sane(&stats[q], q);
    }
    // No normals in the probe tool: no angles.
    assert!(stats.get("theta").is_none() && stats.get("phi").is_none(), "{stats}");
    // Metres became millimetres: positions are hundreds of mm, not < 10.
    let extent = stats["x"]["max"].as_f64().unwrap().abs().max(stats["x"]["min"].as_f64().unwrap().abs());
    assert!(extent > 10.0, "{stats}");
    // The same file again: same SHA-256 of the body.
    let again =
        upload_ok(&app, "tool=optotrak-6-marker-probe&format=c3d", "application/octet-stream", bytes.clone()).await;
    assert_eq!(again["sha256"], session["sha256"]);
    assert_eq!(again["stats"], session["stats"]);
    let frames = frames_of(&app, &session).await;
    assert_eq!(frames["frames"].as_array().unwrap().len(), 140);
    assert_eq!(frames["markers"], json!(["Probe1", "Probe2", "Probe3", "Probe4", "Probe5", "Probe6"]));
}

#[tokio::test]
async fn n3d_upload() {
    let app = setup().await;
    let f0 = vec![Some([-30.0, 40.0, -2200.0]), Some([30.0, 40.0, -2200.0]), Some([-20.0, 0.0, -2200.0]), None];
    let f1 = vec![
        Some([-29.5, 40.25, -2200.0]),
        Some([30.5, 40.25, -2200.0]),
        Some([-19.5, 0.25, -2200.0]),
        Some([10.5, -39.75, -2200.0]),
    ];
    let body = n3d(&[f0, f1], 100.0);
    let session = upload_ok(&app, "tool=quad&format=n3d", "application/octet-stream", body).await;
    assert_eq!((session["frames"].as_u64(), session["frame_rate_hz"].as_f64()), (Some(2), Some(100.0)));
    assert_eq!(session["seen_fraction"], 7.0 / 8.0);
    let frames = frames_of(&app, &session).await;
    assert_same(
        &frames["frames"],
        &json!([
            {"t": 0.0, "positions": [[-30, 40, -2200], [30, 40, -2200], [-20, 0, -2200], null]},
            {"t": 0.01, "positions": [[-29.5, 40.25, -2200], [30.5, 40.25, -2200], [-19.5, 0.25, -2200], [10.5, -39.75, -2200]]}
        ]),
        "frames",
    );
}

#[tokio::test]
async fn n3d_of_the_optotrak_probe_with_columns_matches_the_c3d() {
    let app = setup().await;
    let probe = read_json("testdata/optotrak-probe/probe-tool.json");
    assert_eq!(app.post_json("/api/v1/tools", &probe).await.status(), 201);
    let dir = repo_root().join("testdata/optotrak-probe");
    let c3d = std::fs::read(dir.join("probing_olecrane.c3d")).unwrap();
    let n3d = std::fs::read(dir.join("probing_olecrane.n3d")).unwrap();
    let q = "tool=optotrak-6-marker-probe";
    let bin = "application/octet-stream";
    let from_c3d = upload_ok(&app, &format!("{q}&format=c3d"), bin, c3d).await;
    // 41 unlabelled markers for a 6-marker tool: refused without columns=.
    refused(&app, &format!("{q}&format=n3d"), bin, n3d.clone(), 422, None).await;
    refused(&app, &format!("{q}&format=n3d&columns=1,x"), bin, n3d.clone(), 400, Some("columns")).await;
    refused(&app, &format!("{q}&format=c3d&columns=1,2,3,4,5,6"), bin, n3d.clone(), 422, Some("columns")).await;
    let from_n3d = upload_ok(&app, &format!("{q}&format=n3d&columns=1,2,3,4,5,6"), bin, n3d).await;
    assert_eq!(from_n3d["frames"], 140);
    assert_eq!(from_n3d["seen_fraction"], from_c3d["seen_fraction"]);
    for axis in ["x", "y", "z"] {
        let a = from_c3d["stats"][axis]["mean"].as_f64().unwrap();
        let b = from_n3d["stats"][axis]["mean"].as_f64().unwrap();
        assert!((a - b).abs() < 1e-3, "{axis}: c3d {a} vs n3d {b}");
    }
}

/// Expects a problem with `status` naming `field` (when given), and that nothing was stored.
async fn refused(
    app: &TestApp,
    query: &str,
    content_type: &str,
    body: impl Into<reqwest::Body>,
    status: u16,
    field: Option<&str>,
) {
    let before = app.session_count(TRACKER).await;
    let problem = expect_problem(upload(app, query, content_type, body).await, status).await;
    if let Some(field) = field {
        let fields = error_fields(&problem);
        assert!(fields.iter().any(|f| f == field), "expected field {field:?} in {problem}");
    }
    assert_eq!(app.session_count(TRACKER).await, before, "something was stored after {problem}");
}

const WIDE_HEAD: &str = "frame,time,A_x,A_y,A_z,B_x,B_y,B_z,C_x,C_y,C_z\n";
const POSE_HEAD: &str = "frame,time,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,m32,m33\n";

#[tokio::test]
async fn validation_failures_store_nothing() {
    let app = setup().await;
    let ok_row = "0,0,-30,40,-2200,30,40,-2200,-20,0,-2200\n";
    let csv = "tool=quad&format=csv-wide";
    // Sanity: the good row is accepted.
    upload_ok(&app, csv, "text/csv", format!("{WIDE_HEAD}{ok_row}")).await;
    // 400: text that is not a number, JSON that does not parse, a missing tool, a bad frame rate.
    refused(
        &app,
        csv,
        "text/csv",
        format!("{WIDE_HEAD}0,0,x,40,-2200,30,40,-2200,-20,0,-2200\n"),
        400,
        Some("row 2, column A_x"),
    )
    .await;
    let (status, _) = (400, ());
    let problem = expect_problem(upload(&app, "tool=quad", "application/json", "{\"kind\": ").await, status).await;
    assert!(error_fields(&problem)[0].starts_with("line 1"), "{problem}");
    refused(&app, "format=csv-wide", "text/csv", format!("{WIDE_HEAD}{ok_row}"), 400, Some("tool")).await;
    refused(
        &app,
        "tool=quad&format=csv-wide&frame_rate_hz=fast",
        "text/csv",
        format!("{WIDE_HEAD}{ok_row}"),
        400,
        Some("frame_rate_hz"),
    )
    .await;
    refused(&app, "tool=quad&format=c3d", "application/octet-stream", vec![1u8, 2, 3], 400, None).await;
    // 404: unknown tool, unknown tracker.
    refused(&app, "tool=nope&format=csv-wide", "text/csv", format!("{WIDE_HEAD}{ok_row}"), 404, None).await;
    let r = app
        .client
        .post(app.url("/api/v1/trackers/nope/sessions?tool=quad&format=csv-wide"))
        .header("content-type", "text/csv")
        .body(format!("{WIDE_HEAD}{ok_row}"))
        .send()
        .await
        .unwrap();
    expect_problem(r, 404).await;
    expect_problem(app.get("/api/v1/trackers/nope/sessions").await, 404).await;
    // 415: unknown format, CSV or binary without format=, unknown content type.
    refused(&app, "tool=quad&format=xml", "text/csv", format!("{WIDE_HEAD}{ok_row}"), 415, Some("format")).await;
    refused(&app, "tool=quad", "text/csv", format!("{WIDE_HEAD}{ok_row}"), 415, Some("format")).await;
    refused(&app, "tool=quad", "application/octet-stream", vec![0u8; 300], 415, Some("format")).await;
    refused(&app, "tool=quad", "application/xml", "<x/>", 415, Some("format")).await;
    // 422: NaN, inf, ragged rows, unknown marker ids, duplicate frames, non-rotations, no usable frame.
    refused(
        &app,
        csv,
        "text/csv",
        format!("{WIDE_HEAD}0,0,NaN,40,-2200,30,40,-2200,-20,0,-2200\n"),
        422,
        Some("row 2, column A_x"),
    )
    .await;
    refused(
        &app,
        csv,
        "text/csv",
        format!("{WIDE_HEAD}{ok_row}1,0.1,inf,40,-2200,30,40,-2200,-20,0,-2200\n"),
        422,
        Some("row 3, column A_x"),
    )
    .await;
    refused(&app, csv, "text/csv", format!("{WIDE_HEAD}{ok_row}1,0.1,-30,40\n"), 422, Some("row 3")).await;
    refused(&app, csv, "text/csv", format!("{WIDE_HEAD}{ok_row}{ok_row}"), 422, Some("row 3, column frame")).await;
    let unknown =
        json!({"kind": "markers", "markers": ["A", "Z"], "frames": [{"t": 0, "positions": [[1, 2, 3], null]}]});
    refused(&app, "tool=quad", "application/json", unknown.to_string(), 422, Some("markers[1]")).await;
    let nan_json =
        "{\"kind\": \"markers\", \"markers\": [\"A\"], \"frames\": [{\"t\": 0, \"positions\": [[1e999, 2, 3]]}]}";
    // JSON has no NaN/inf: an out-of-range number does not parse (400).
    refused(&app, "tool=quad", "application/json", nan_json, 400, None).await;
    let long_dup = "frame,time,marker,x,y,z\n0,0,A,1,2,3\n0,0,A,1,2,3\n";
    refused(&app, "tool=quad&format=csv-long", "text/csv", long_dup, 422, None).await;
    let scaled = format!("{POSE_HEAD}0,0,2,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1\n");
    refused(&app, "tool=quad&format=csv-poses", "text/csv", scaled, 422, Some("row 2")).await;
    let reflection = json!({"kind": "poses", "frames": [{"t": 0, "matrix": [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}]});
    refused(&app, "tool=quad", "application/json", reflection.to_string(), 422, Some("frames[0].matrix")).await;
    let unseen = json!({"kind": "markers", "markers": ["A", "B"], "frames": [{"t": 0, "positions": [null, null]}]});
    refused(&app, "tool=quad", "application/json", unseen.to_string(), 422, Some("frames")).await;
    refused(&app, csv, "text/csv", WIDE_HEAD, 422, Some("frames")).await;
    refused(
        &app,
        "tool=quad&format=csv-wide&frame_rate_hz=-1",
        "text/csv",
        format!("{WIDE_HEAD}{ok_row}"),
        422,
        Some("frame_rate_hz"),
    )
    .await;
    assert_eq!(app.session_count(TRACKER).await, 1);
}

#[tokio::test]
async fn bodies_over_the_upload_limit_are_413() {
    let app = setup_with(spawn_app_with(|c| c.upload_limit = 4096).await).await;
    let mut body = WIDE_HEAD.to_string();
    for j in 0..200 {
        body.push_str(&format!("{j},{},-30,40,-2200,30,40,-2200,-20,0,-2200\n", j as f64 / 30.0));
    }
    assert!(body.len() > 4096);
    refused(&app, "tool=quad&format=csv-wide", "text/csv", body.clone(), 413, Some("body")).await;
    // Without Content-Length (chunked, over raw TCP): the limit holds while reading.
    let before = app.session_count(TRACKER).await;
    let host = app.address.trim_start_matches("http://");
    let mut request = format!(
        "POST /api/v1/trackers/{TRACKER}/sessions?tool=quad&format=csv-wide HTTP/1.1\r\nHost: {host}\r\n\
         Content-Type: text/csv\r\nTransfer-Encoding: chunked\r\nConnection: close\r\n\r\n"
    );
    for chunk in body.as_bytes().chunks(1000) {
        request.push_str(&format!("{:x}\r\n{}\r\n", chunk.len(), std::str::from_utf8(chunk).unwrap()));
    }
    request.push_str("0\r\n\r\n");
    let answer = raw_http(&app, request.as_bytes()).await;
    assert!(answer.starts_with("HTTP/1.1 413"), "{answer}");
    assert!(answer.to_ascii_lowercase().contains("content-type: application/problem+json"), "{answer}");
    assert_eq!(app.session_count(TRACKER).await, before);
    // Under the limit is fine.
    let small: String = body.lines().take(20).map(|l| format!("{l}\n")).collect();
    upload_ok(&app, "tool=quad&format=csv-wide", "text/csv", small).await;
}

/// Sends `request` over a new TCP connection and returns the whole answer as text.
async fn raw_http(app: &TestApp, request: &[u8]) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let addr = app.address.trim_start_matches("http://");
    let mut stream = tokio::net::TcpStream::connect(addr).await.unwrap();
    // The server may answer 413 and close before reading everything: ignore write errors.
    let _ = stream.write_all(request).await;
    let mut answer = Vec::new();
    let _ = stream.read_to_end(&mut answer).await;
    String::from_utf8_lossy(&answer).into_owned()
}

#[tokio::test]
async fn delete_then_404() {
    let app = setup().await;
    let doc = json!({"kind": "markers", "markers": ["A", "B", "C"], "frames": [{"t": 0, "positions": [[-30, 40, 0], [30, 40, 0], [-20, 0, 0]]}]});
    let session = upload_ok(&app, "tool=quad", "application/json", doc.to_string()).await;
    let id = session["id"].as_i64().unwrap();
    assert_eq!(app.session_count(TRACKER).await, 1);
    let r = app.client.delete(app.url(&format!("/api/v1/sessions/{id}"))).send().await.unwrap();
    assert_eq!(r.status(), 204);
    expect_problem(app.get(&format!("/api/v1/sessions/{id}")).await, 404).await;
    expect_problem(app.get(&format!("/api/v1/sessions/{id}/frames")).await, 404).await;
    let r = app.client.delete(app.url(&format!("/api/v1/sessions/{id}"))).send().await.unwrap();
    expect_problem(r, 404).await;
    assert_eq!(app.session_count(TRACKER).await, 0);
    expect_problem(app.get("/api/v1/sessions/abc").await, 400).await;
}
