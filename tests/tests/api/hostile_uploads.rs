//! Hostile and careless uploads over real HTTP: the caps on tool markers and
//! on `frames × markers`, the Content-Type each format needs, unknown JSON
//! keys and JSON paths, byte-order marks, the one frame-order rule, RFC 4180
//! quoting, and the n3d and C3D errors that say what to do. Every refusal is
//! problem+json naming the field, and stores nothing.

use serde_json::{Value, json};
use trackerr_tests::{TestApp, error_fields, expect_problem, n3d, spawn_app, spawn_app_with};

const TRACKER: &str = "lab";
const WIDE_HEAD: &str = "frame,time,A_x,A_y,A_z,B_x,B_y,B_z,C_x,C_y,C_z\n";

/// A tool of the given marker ids on a non-collinear layout.
fn tool(name: &str, ids: &[String]) -> Value {
    let markers: Vec<Value> = ids
        .iter()
        .enumerate()
        .map(|(k, id)| json!({"id": id, "position": [k as f64 * 10.0, (k * k % 31) as f64, (k % 5) as f64]}))
        .collect();
    json!({"name": name, "units": "mm", "markers": markers})
}

fn ids(n: usize) -> Vec<String> {
    (0..n).map(|k| format!("M{k}")).collect()
}

async fn setup_with(app: TestApp) -> TestApp {
    assert_eq!(app.post_json("/api/v1/trackers", &json!({"name": TRACKER})).await.status(), 201);
    let abc: Vec<String> = ["A", "B", "C"].iter().map(|s| s.to_string()).collect();
    assert_eq!(app.post_json("/api/v1/tools", &tool("abc", &abc)).await.status(), 201);
    app
}

async fn upload(
    app: &TestApp,
    query: &str,
    content_type: Option<&str>,
    body: impl Into<reqwest::Body>,
) -> reqwest::Response {
    let mut r = app.client.post(app.url(&format!("/api/v1/trackers/{TRACKER}/sessions?{query}")));
    if let Some(ct) = content_type {
        r = r.header("content-type", ct);
    }
    r.body(body).send().await.expect("upload")
}

/// Expects `status` problem+json whose first error names `field`; returns the problem.
async fn refused(
    app: &TestApp,
    query: &str,
    content_type: Option<&str>,
    body: impl Into<reqwest::Body>,
    status: u16,
    field: &str,
) -> Value {
    let problem = expect_problem(upload(app, query, content_type, body).await, status).await;
    assert_eq!(error_fields(&problem).first().map(String::as_str), Some(field), "{problem}");
    problem
}

async fn stored(app: &TestApp, query: &str, content_type: &str, body: impl Into<reqwest::Body>) -> Value {
    let r = upload(app, query, Some(content_type), body).await;
    let status = r.status().as_u16();
    let v: Value = r.json().await.unwrap();
    assert_eq!(status, 201, "{v}");
    v
}

fn wide_rows(frames: usize) -> String {
    let mut s = WIDE_HEAD.to_string();
    for j in 0..frames {
        s.push_str(&format!("{j},{},0,0,0,10,0,0,0,10,0\n", j as f64 * 0.01));
    }
    s
}

#[tokio::test]
async fn tools_over_the_marker_cap_are_422_naming_markers() {
    let app = setup_with(spawn_app().await).await;
    let problem = expect_problem(app.post_json("/api/v1/tools", &tool("big", &ids(257))).await, 422).await;
    assert_eq!(error_fields(&problem), ["markers"], "{problem}");
    assert!(problem["detail"].as_str().unwrap().contains("at most 256"), "{problem}");
    assert_eq!(app.get("/api/v1/tools/big").await.status(), 404);
    assert_eq!(app.post_json("/api/v1/tools", &tool("max", &ids(256))).await.status(), 201);
    // Faulty markers count too, and the cap is the configured one.
    let app = setup_with(spawn_app_with(|c| c.max_tool_markers = 5).await).await;
    let mut t = tool("six", &ids(4));
    t["faulty_markers"] = json!([{"id": "F1", "position": [1, 2, 3]}, {"id": "F2", "position": [3, 2, 1]}]);
    let problem = expect_problem(app.post_json("/api/v1/tools", &t).await, 422).await;
    assert_eq!(error_fields(&problem), ["markers"], "{problem}");
}

#[tokio::test]
async fn uploads_over_the_sample_cap_are_413_naming_frames() {
    // 3-marker tool, a cap of 30 samples: 10 frames fit, 11 do not.
    let app = setup_with(spawn_app_with(|c| c.max_upload_samples = 30).await).await;
    stored(&app, "tool=abc&format=csv-wide", "text/csv", wide_rows(10)).await;
    let p = refused(&app, "tool=abc&format=csv-wide", Some("text/csv"), wide_rows(11), 413, "frames").await;
    assert!(p["detail"].as_str().unwrap().contains("--max-upload-samples"), "{p}");
    let mut long = String::from("frame,time,marker,x,y,z\n");
    for j in 0..11 {
        long.push_str(&format!("{j},{},A,1,2,3\n", j as f64 * 0.01));
    }
    refused(&app, "tool=abc&format=csv-long", Some("text/csv"), long, 413, "frames").await;
    let frames: Vec<Value> = (0..11).map(|j| json!({"t": j as f64 * 0.01, "positions": [[1, 2, 3]]})).collect();
    let doc = json!({"kind": "markers", "markers": ["A"], "frames": frames});
    refused(&app, "tool=abc", Some("application/json"), doc.to_string(), 413, "frames").await;
    // A pose counts as 6 samples: 5 fit in 30, 6 do not.
    let mut poses = String::from("frame,time,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,m32,m33\n");
    for j in 0..6 {
        poses.push_str(&format!("{j},{j},1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1\n"));
    }
    refused(&app, "tool=abc&format=csv-poses", Some("text/csv"), poses, 413, "frames").await;
    assert_eq!(app.session_count(TRACKER).await, 1, "only the upload within the cap is stored");
}

#[tokio::test]
async fn each_format_needs_its_content_type() {
    let app = setup_with(spawn_app().await).await;
    let body = wide_rows(3);
    // The cross-site "simple request" types, whatever format= says. (With a
    // foreign `Origin` the request is 403 before this: hostile_requests.rs.)
    for ct in ["text/plain", "application/x-www-form-urlencoded", "multipart/form-data; boundary=x"] {
        let r = app
            .client
            .post(app.url(&format!("/api/v1/trackers/{TRACKER}/sessions?tool=abc&format=csv-wide")))
            .header("content-type", ct)
            .body(body.clone())
            .send()
            .await
            .unwrap();
        let problem = expect_problem(r, 415).await;
        assert_eq!(error_fields(&problem), ["Content-Type"], "{ct}: {problem}");
    }
    refused(&app, "tool=abc&format=csv-wide", None, body.clone(), 415, "Content-Type").await;
    refused(&app, "tool=abc&format=csv-wide", Some("application/octet-stream"), body.clone(), 415, "Content-Type")
        .await;
    refused(&app, "tool=abc&format=c3d", Some("text/csv"), vec![0u8; 600], 415, "Content-Type").await;
    refused(&app, "tool=abc&format=json", Some("text/csv"), "{}", 415, "Content-Type").await;
    assert_eq!(app.session_count(TRACKER).await, 0);
    stored(&app, "tool=abc&format=csv-wide", "text/csv; charset=utf-8", body).await;
    let doc = json!({"kind": "markers", "markers": ["A"], "frames": [{"t": 0.0, "positions": [[1, 2, 3]]}]});
    stored(&app, "tool=abc&format=json", "application/json", doc.to_string()).await;
}

#[tokio::test]
async fn json_refuses_unknown_keys_names_paths_and_accepts_a_bom() {
    let app = setup_with(spawn_app().await).await;
    let json_ct = Some("application/json");
    let frame = |t: f64| json!({"t": t, "positions": [[1, 2, 3], null]});
    let doc = |frames: Vec<Value>| json!({"kind": "markers", "markers": ["A", "B"], "frames": frames});
    let mut with_rate = doc(vec![frame(0.0)]);
    with_rate["frame_rate"] = json!(100);
    let p = refused(&app, "tool=abc", json_ct, with_rate.to_string(), 400, "frame_rate").await;
    assert!(p["detail"].as_str().unwrap().contains("unknown field"), "{p}");
    let mut bad_t = doc(vec![frame(0.0), frame(0.1)]);
    bad_t["frames"][1]["t"] = json!("0.1");
    refused(&app, "tool=abc", json_ct, bad_t.to_string(), 400, "frames[1].t").await;
    let mut extra = doc(vec![frame(0.0)]);
    extra["frames"][0]["seen"] = json!(true);
    refused(&app, "tool=abc", json_ct, extra.to_string(), 400, "frames[0].seen").await;
    assert_eq!(app.session_count(TRACKER).await, 0);
    let ok = doc(vec![frame(0.0), frame(0.1)]);
    let session = stored(&app, "tool=abc", "application/json", format!("\u{feff}{ok}")).await;
    assert_eq!(session["frames"], 2, "{session}");
}

#[tokio::test]
async fn one_frame_order_rule_for_every_format() {
    let app = setup_with(spawn_app().await).await;
    let csv = Some("text/csv");
    // JSON: duplicate and decreasing times.
    let frame = |t: f64| json!({"t": t, "positions": [[1, 2, 3]]});
    for times in [[0.5, 0.5], [0.5, 0.4]] {
        let doc = json!({"kind": "markers", "markers": ["A"], "frames": [frame(times[0]), frame(times[1])]});
        let p = refused(&app, "tool=abc", Some("application/json"), doc.to_string(), 422, "frames[1].t").await;
        assert!(p["detail"].as_str().unwrap().contains("strictly increase"), "{p}");
    }
    let identity = "1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1";
    let poses = json!({"kind": "poses", "frames": [
        {"t": 1.0, "matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]},
        {"t": 0.0, "matrix": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}]});
    refused(&app, "tool=abc", Some("application/json"), poses.to_string(), 422, "frames[1].t").await;
    // csv-wide: reversed frames, and equal times.
    let reversed = format!("{WIDE_HEAD}1,0.1,0,0,0,10,0,0,0,10,0\n0,0,0,0,0,10,0,0,0,10,0\n");
    refused(&app, "tool=abc&format=csv-wide", csv, reversed, 422, "row 3, column frame").await;
    let same_time = format!("{WIDE_HEAD}0,0.1,0,0,0,10,0,0,0,10,0\n1,0.1,0,0,0,10,0,0,0,10,0\n");
    refused(&app, "tool=abc&format=csv-wide", csv, same_time, 422, "row 3, column time").await;
    // csv-poses: reversed.
    let head = "frame,time,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,m32,m33\n";
    let reversed = format!("{head}1,0.1,{identity}\n0,0,{identity}\n");
    refused(&app, "tool=abc&format=csv-poses", csv, reversed, 422, "row 3, column frame").await;
    // csv-long: a later frame at an earlier time.
    let long = "frame,time,marker,x,y,z\n0,0.1,A,1,2,3\n1,0.05,A,1,2,3\n";
    refused(&app, "tool=abc&format=csv-long", csv, long, 422, "row 3, column time").await;
    assert_eq!(app.session_count(TRACKER).await, 0);
}

#[tokio::test]
async fn quoted_csv_cells_parse() {
    let app = setup_with(spawn_app().await).await;
    let quoted: Vec<String> = ["P,1", "P\"2", "P3"].iter().map(|s| s.to_string()).collect();
    assert_eq!(app.post_json("/api/v1/tools", &tool("quoted", &quoted)).await.status(), 201);
    let long = "frame,time,marker,x,y,z\n0,0,\"P,1\",0,0,0\n0,0,\"P\"\"2\",10,0,0\n0,0,P3,0,10,0\n";
    let session = stored(&app, "tool=quoted&format=csv-long", "text/csv", long).await;
    assert_eq!(session["seen_fraction"], 1.0, "{session}");
    let wide = "\u{feff}frame,time,\"P,1_x\",\"P,1_y\",\"P,1_z\"\n\"0\",\"0\",\"1\",2,3\n";
    stored(&app, "tool=quoted&format=csv-wide", "text/csv", wide).await;
    let open = "frame,time,marker,x,y,z\n0,0,\"P,1,0,0,0\n";
    refused(&app, "tool=quoted&format=csv-long", Some("text/csv"), open, 400, "row 2").await;
}

/// An n3d file at 100 Hz of `frames` frames of `markers` markers, every marker seen.
fn n3d_of(markers: usize, frames: usize) -> Vec<u8> {
    let frame: Vec<Option<[f32; 3]>> = (0..markers).map(|k| Some([k as f32 * 10.0, (k * k) as f32, 0.0])).collect();
    n3d(&vec![frame; frames], 100.0)
}

#[tokio::test]
async fn n3d_columns_and_count_errors_say_what_to_do() {
    let app = setup_with(spawn_app().await).await;
    let bin = Some("application/octet-stream");
    let p = refused(&app, "tool=abc&format=n3d", bin, n3d_of(4, 2), 422, "header").await;
    assert!(p["detail"].as_str().unwrap().contains("columns="), "{p}");
    let p = refused(&app, "tool=abc&format=n3d&columns=1,1,1", bin, n3d_of(4, 2), 422, "columns").await;
    assert!(p["detail"].as_str().unwrap().contains("twice"), "{p}");
    assert_eq!(app.session_count(TRACKER).await, 0);
    let session = stored(&app, "tool=abc&format=n3d&columns=1,2,4", "application/octet-stream", n3d_of(4, 2)).await;
    assert_eq!(session["ignored_labels"], json!(["#3"]), "{session}");
}

/// A C3D file (Intel, float storage, 50 Hz) of `labels`, every point seen.
fn c3d(labels: &[&str], frames: usize) -> Vec<u8> {
    let mut b = vec![0u8; 1024];
    b[0] = 2;
    b[1] = 0x50;
    let word = |b: &mut Vec<u8>, k: usize, v: u16| b[2 * k..2 * k + 2].copy_from_slice(&v.to_le_bytes());
    word(&mut b, 1, labels.len() as u16);
    word(&mut b, 3, 1);
    word(&mut b, 4, frames as u16);
    b[12..16].copy_from_slice(&(-1.0f32).to_le_bytes());
    word(&mut b, 8, 3);
    b[20..24].copy_from_slice(&50.0f32.to_le_bytes());
    let mut p = vec![1u8, 80, 1, 0x54];
    let record = |p: &mut Vec<u8>, id: i8, name: &str, body: &[u8]| {
        p.push(name.len() as u8);
        p.push(id as u8);
        p.extend_from_slice(name.as_bytes());
        p.extend_from_slice(&((body.len() + 2) as i16).to_le_bytes());
        p.extend_from_slice(body);
    };
    record(&mut p, -1, "POINT", &[0]);
    let mut l = vec![0xFFu8, 2, 8, labels.len() as u8];
    for label in labels {
        l.extend_from_slice(format!("{label:<8}").as_bytes());
    }
    l.push(0);
    record(&mut p, 1, "LABELS", &l);
    b[512..512 + p.len()].copy_from_slice(&p);
    for j in 0..frames {
        for k in 0..labels.len() {
            for v in [k as f32 * 10.0, (k * k) as f32 + j as f32 * 0.1, 0.0, 0.0] {
                b.extend_from_slice(&v.to_le_bytes());
            }
        }
    }
    b
}

#[tokio::test]
async fn c3d_errors_list_labels_and_name_the_damaged_byte() {
    let app = setup_with(spawn_app().await).await;
    let bin = Some("application/octet-stream");
    let p = refused(&app, "tool=abc&format=c3d", bin, c3d(&["LASI", "RASI"], 3), 422, "POINT:LABELS").await;
    let detail = p["detail"].as_str().unwrap();
    assert!(
        detail.contains(r#"labels found: "LASI", "RASI""#) && detail.contains(r#"ids wanted: "A", "B", "C""#),
        "{p}"
    );
    let mut damaged = c3d(&["A", "B", "C"], 3);
    damaged[512 + 4 + 2] = 0x07; // the first byte of the first record's name
    let p = refused(&app, "tool=abc&format=c3d", bin, damaged, 400, "parameters").await;
    assert!(p["detail"].as_str().unwrap().contains("parameter section damaged at byte 518"), "{p}");
    assert_eq!(app.session_count(TRACKER).await, 0);
    stored(&app, "tool=abc&format=c3d", "application/octet-stream", c3d(&["A", "B", "C"], 3)).await;
}

#[tokio::test]
async fn streamed_frames_are_the_document_in_many_chunks() {
    let app = setup_with(spawn_app().await).await;
    // About 400 KB of JSON: several chunks of the streamed answer.
    let frames: Vec<Value> = (0..4000)
        .map(|j| {
            let t = j as f64 / 30.0;
            json!({"t": t, "positions": [[t - 805.285123456789, 1.0 / 3.0, -2206.1], null, [0.1, 0.2, 0.30000000000000004]]})
        })
        .collect();
    let doc = json!({"kind": "markers", "frame_rate_hz": 30.0, "markers": ["A", "B", "C"], "frames": frames});
    let session = stored(&app, "tool=abc", "application/json", doc.to_string()).await;
    let r = app.get(&format!("/api/v1/sessions/{}/frames", session["id"])).await;
    assert_eq!(r.status(), 200);
    assert!(r.headers()["content-type"].to_str().unwrap().starts_with("application/json"));
    let text = r.text().await.unwrap();
    assert!(text.len() > 300_000);
    assert!(text.starts_with(r#"{"kind":"markers","frame_rate_hz":30.0,"markers":["A","B","C"],"frames":[{"t":0.0,"#));
    assert_eq!(serde_json::from_str::<Value>(&text).unwrap(), doc, "the streamed document is the uploaded one");
    let poses = json!({"kind": "poses", "frames": [
        {"t": 0.0, "matrix": [[1.0, 0.0, 0.0, -805.25], [0.0, 1.0, 0.0, 2.0], [0.0, 0.0, 1.0, 3.0], [0.0, 0.0, 0.0, 1.0]]}]});
    let session = stored(&app, "tool=abc", "application/json", poses.to_string()).await;
    let text = app.get(&format!("/api/v1/sessions/{}/frames", session["id"])).await.text().await.unwrap();
    assert_eq!(serde_json::from_str::<Value>(&text).unwrap(), poses);
}
