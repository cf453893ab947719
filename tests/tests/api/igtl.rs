//! The OpenIGTLink service (README, "OpenIGTLink") over real TCP: the answers
//! to TRANSFORM and POINT frames equal `/correct` and `/predict` for the same
//! inputs, malformed messages are refused with a STATUS and the connection
//! goes on (or closes, as documented), and the proxy relays an upstream
//! server's stream with the answers added, reconnecting when it goes away.

use super::realtime::{facing_pose, markers_json, measured_frame, pose_json, tracker_with_active};
use serde_json::{Value, json};
use std::time::Duration;
use tokio::io::AsyncWriteExt;
use tokio::net::{TcpListener, TcpStream};
use trackerr_core::geometry::{Rigid, Vec3};
use trackerr_core::model::ErrorModel;
use trackerr_server::igtl::{
    Content, HEADER_SIZE, Message, MetadataEntry, PointElement, StringContent, Timestamp, Transform, encode,
};
use trackerr_server::igtl_service::framer::{Event, Framer};
use trackerr_server::igtl_service::{IgtlConfig, Service};
use trackerr_tests::{TestApp, composite, read_json, spawn_app_with};

const TIMESTAMP: Timestamp = Timestamp { seconds: 1_700_000_000, fraction: 1 << 30 };

/// A raw OpenIGTLink peer.
struct Peer {
    stream: TcpStream,
    framer: Framer,
}

impl Peer {
    async fn connect(addr: impl tokio::net::ToSocketAddrs) -> Self {
        let stream = TcpStream::connect(addr).await.unwrap();
        Peer { stream, framer: Framer::new(Default::default()) }
    }

    async fn send(&mut self, message: &Message) {
        self.send_raw(&encode(message).unwrap()).await;
    }

    async fn send_raw(&mut self, bytes: &[u8]) {
        self.stream.write_all(bytes).await.unwrap();
    }

    /// The next message (raw bytes too), or `None` at the end of the stream.
    async fn recv_raw(&mut self) -> Option<(Message, Vec<u8>)> {
        loop {
            if let Some(event) = self.framer.next_event() {
                match event {
                    Event::Message { message, raw } => return Some((message, self.framer.raw(raw).to_vec())),
                    other => panic!("trackerr sent what the codec refuses: {other:?}"),
                }
            }
            let more = tokio::time::timeout(Duration::from_secs(10), self.framer.fill(&mut self.stream))
                .await
                .expect("an answer within 10 s");
            if !more.unwrap_or(false) {
                return None;
            }
        }
    }

    async fn recv(&mut self) -> Message {
        self.recv_raw().await.expect("a message, not the end of the stream").0
    }

    async fn closed(&mut self) -> bool {
        self.recv_raw().await.is_none()
    }
}

fn message(version: u16, device: &str, metadata: Vec<MetadataEntry>, content: Content) -> Message {
    let message_id = if version >= 2 { 7 } else { 0 };
    Message { version, device_name: device.into(), timestamp: TIMESTAMP, message_id, metadata, content }
}

/// The TRANSFORM of a pose, f32 (rotation by columns, then translation).
fn transform(p: &Rigid) -> Transform {
    let mut matrix = [0f32; 12];
    for c in 0..4 {
        for r in 0..3 {
            matrix[c * 3 + r] = if c < 3 { p.rotation[(r, c)] } else { p.translation[r] } as f32;
        }
    }
    Transform { matrix }
}

/// The pose a TRANSFORM holds, as the f64 values of its f32s.
fn pose_of(t: &Transform) -> Rigid {
    Rigid {
        rotation: trackerr_core::geometry::Mat3::from_fn(|r, c| f64::from(t.matrix[c * 3 + r])),
        translation: Vec3::new(f64::from(t.matrix[9]), f64::from(t.matrix[10]), f64::from(t.matrix[11])),
    }
}

fn status(m: &Message) -> (u16, String) {
    match &m.content {
        Content::Status(s) => (s.code, s.message.clone()),
        _ => panic!("expected a STATUS, got {m:?}"),
    }
}

fn meta<'a>(m: &'a Message, key: &str) -> &'a str {
    m.metadata.iter().find(|e| e.key == key).and_then(|e| e.value_str()).unwrap_or_else(|| panic!("no {key:?}"))
}

fn meta_json(m: &Message, key: &str) -> Value {
    serde_json::from_str(meta(m, key)).unwrap()
}

async fn app_with_igtl(configure: impl FnOnce(&mut IgtlConfig)) -> TestApp {
    let mut igtl = IgtlConfig::new("127.0.0.1:0");
    igtl.tracker = Some("certus".into());
    configure(&mut igtl);
    spawn_app_with(move |c| c.igtl = Some(igtl)).await
}

/// The reported pose of a noise-free composite frame under the paper's model.
fn reported_pose() -> (Rigid, Vec<Vec3>) {
    let tool = composite();
    let measured = measured_frame(&tool, &facing_pose(), &ErrorModel::paper_table3());
    (trackerr_core::registration::register(&tool.positions(), &measured).unwrap(), measured)
}

/// Asserts that `corr` and `err` are what `/correct` (with `body`) and then
/// `/predict` at its pose answer: the pose to f32 rounding of the same f64
/// numbers, the figures exactly.
async fn assert_same_as_http(app: &TestApp, body: Value, corr: &Message, err: &Message) -> Value {
    let corrected: Value = app.post_json("/api/v1/trackers/certus/correct", &body).await.json().await.unwrap();
    let Content::Transform(t) = &corr.content else { panic!("Corr is a TRANSFORM") };
    let served = pose_of(t);
    for r in 0..3 {
        for c in 0..3 {
            assert_eq!(served.rotation[(r, c)], corrected["pose"]["rotation"][r][c].as_f64().unwrap() as f32 as f64);
        }
        assert_eq!(served.translation[r], corrected["pose"]["translation"][r].as_f64().unwrap() as f32 as f64);
    }
    let mut predict =
        json!({"tool": "composite", "model": {"model_id": corrected["model_id"]}, "pose": corrected["pose"]});
    if body.get("markers").is_some() {
        predict["visible"] = json!(corrected["corrected"].as_object().unwrap().keys().collect::<Vec<_>>());
    }
    let predicted: Value = app.post_json("/api/v1/predict", &predict).await.json().await.unwrap();
    assert_eq!(meta(err, "model_id"), corrected["model_id"].to_string());
    assert_eq!(meta(err, "model"), predicted["model"]);
    assert_eq!(meta_json(err, "fre_mm"), corrected["fre_mm"]);
    let Content::Point(points) = &err.content else { panic!("Err is a POINT") };
    let targets = predicted["targets"].as_object().unwrap();
    assert_eq!(points.len(), targets.len());
    let pose: Rigid = serde_json::from_value::<trackerr_api::model::Pose>(corrected["pose"].clone()).unwrap().to_core();
    let tool = composite();
    for p in points {
        let figures = &targets[&p.name];
        assert_eq!(meta_json(err, &format!("{}.bias_mm", p.name)), figures["bias_mm"]);
        assert_eq!(meta_json(err, &format!("{}.covariance_mm2", p.name)), figures["covariance_mm2"]);
        assert_eq!(meta_json(err, &format!("{}.rms_mm", p.name)), figures["rms_mm"]);
        assert_eq!(p.diameter, (2.0 * figures["rms_mm"].as_f64().unwrap()) as f32);
        let at = pose.apply(&tool.tip.unwrap());
        assert_eq!(p.position, [at.x as f32, at.y as f32, at.z as f32], "{}", p.name);
    }
    predicted
}

#[tokio::test]
async fn a_transform_is_answered_as_correct_and_predict_answer_it() {
    let app = app_with_igtl(|_| {}).await;
    let model_id = tracker_with_active(&app, "certus", &read_json("reference/table3-model.json")).await;
    let (reported, _) = reported_pose();
    let t = transform(&reported);
    for version in [1, 2] {
        let mut peer = Peer::connect(app.igtl.unwrap()).await;
        peer.send(&message(version, "composite", vec![], Content::Transform(t))).await;
        let corr = peer.recv().await;
        let err = peer.recv().await;
        assert_eq!((corr.device_name.as_str(), corr.version), ("compositeCorr", version));
        assert_eq!((err.device_name.as_str(), err.version), ("compositeErr", 2), "metadata needs version 2");
        assert_eq!((corr.timestamp, err.timestamp), (TIMESTAMP, TIMESTAMP));
        assert_eq!(meta(&err, "model_id"), model_id.to_string());
        assert!(meta_json(&err, "pose_residual_mm").as_f64().unwrap() < 1e-6);
        assert_eq!(meta(&err, "converged"), "true", "the f32 pose's rotation is made exact first");
        assert_eq!(meta_json(&err, "clamped_markers"), json!(["C34"]));
        let warnings = meta_json(&err, "warnings");
        assert!(warnings.as_array().unwrap().iter().all(|w| w.as_str().unwrap().contains("domain")), "{warnings}");
        let body = json!({"tool": "composite", "pose": pose_json(&pose_of(&t))});
        assert_same_as_http(&app, body, &corr, &err).await;
        // The correction moved the pose (the model has a systematic part).
        let Content::Transform(c) = &corr.content else { unreachable!() };
        assert!((pose_of(c).translation - reported.translation).norm() > 0.01);
    }

    // Activation applies to the next frame.
    let random_only = serde_json::to_value(ErrorModel::independent(Vec3::new(0.02, 0.03, 0.1))).unwrap();
    let rec: Value = app.post_json("/api/v1/trackers/certus/models", &random_only).await.json().await.unwrap();
    let r = app
        .client
        .put(app.url("/api/v1/trackers/certus/active-model"))
        .json(&json!({"model_id": rec["id"]}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    let mut peer = Peer::connect(app.igtl.unwrap()).await;
    peer.send(&message(1, "composite", vec![], Content::Transform(t))).await;
    let corr = peer.recv().await;
    let err = peer.recv().await;
    assert_eq!(meta(&err, "model_id"), rec["id"].to_string());
    assert_eq!(corr.content, Content::Transform(t), "no systematic part: the pose as reported");
}

#[tokio::test]
async fn a_point_frame_of_markers_is_answered_like_correct_with_markers() {
    let app = app_with_igtl(|_| {}).await;
    tracker_with_active(&app, "certus", &read_json("reference/table3-model.json")).await;
    let tool = composite();
    let (_, measured) = reported_pose();
    let keep = ["P1", "P2", "P5", "C11", "C12", "C21", "C33", "C44"];
    let points: Vec<PointElement> = tool
        .markers
        .iter()
        .zip(&measured)
        .filter(|(m, _)| keep.contains(&m.id.as_str()))
        .map(|(m, x)| PointElement {
            name: m.id.clone(),
            group: "markers".into(),
            rgba: [0, 255, 0, 255],
            position: [x.x as f32, x.y as f32, x.z as f32],
            diameter: 5.0,
            owner: String::new(),
        })
        .collect();
    let as_f64: Vec<Vec3> = tool
        .markers
        .iter()
        .map(|m| {
            let p = points.iter().find(|p| p.name == m.id).map_or([0.0; 3], |p| p.position);
            Vec3::new(p[0].into(), p[1].into(), p[2].into())
        })
        .collect();
    let tracker = MetadataEntry::text("json", "1");
    let mut peer = Peer::connect(app.igtl.unwrap()).await;
    peer.send(&message(2, "composite", vec![tracker], Content::Point(points))).await;
    let corr = peer.recv().await;
    let err = peer.recv().await;
    let string = peer.recv().await;
    let body = json!({"tool": "composite", "markers": markers_json(&tool, &as_f64, |id| keep.contains(&id))});
    let predicted = assert_same_as_http(&app, body, &corr, &err).await;
    assert_eq!(string.device_name, "compositeErr");
    let Content::String(StringContent { bytes, .. }) = &string.content else { panic!("a STRING") };
    assert_eq!(serde_json::from_slice::<Value>(bytes).unwrap(), predicted, "the same JSON as /predict");
    assert_eq!(meta_json(&err, "warnings"), json!([]));
}

#[tokio::test]
async fn malformed_messages_are_refused_and_the_connection_goes_on() {
    let app = app_with_igtl(|c| c.max_errors = 4).await;
    tracker_with_active(&app, "certus", &read_json("reference/table3-model.json")).await;
    let (reported, _) = reported_pose();
    let good = encode(&message(1, "composite", vec![], Content::Transform(transform(&reported)))).unwrap();
    let addr = app.igtl.unwrap();

    let mut peer = Peer::connect(addr).await;
    let mut bad_crc = good.clone();
    bad_crc[HEADER_SIZE - 1] ^= 0xFF;
    let mut unknown = good.clone();
    unknown[2..14].copy_from_slice(b"NOTATYPE\0\0\0\0");
    let crc = trackerr_server::igtl::crc64(&unknown[HEADER_SIZE..]);
    unknown[50..58].copy_from_slice(&crc.to_be_bytes());
    let mut truncated = good[..HEADER_SIZE].to_vec();
    truncated[42..50].copy_from_slice(&20u64.to_be_bytes());
    truncated.extend_from_slice(&good[HEADER_SIZE..HEADER_SIZE + 20]);
    let crc = trackerr_server::igtl::crc64(&truncated[HEADER_SIZE..]);
    truncated[50..58].copy_from_slice(&crc.to_be_bytes());
    for (bytes, code) in [(&bad_crc, 9), (&unknown, 12), (&truncated, 0)] {
        peer.send_raw(bytes).await;
        let (c, text) = status(&peer.recv().await);
        assert_eq!(c, code, "{text}");
        peer.send_raw(&good).await;
        assert_eq!(peer.recv().await.device_name, "compositeCorr", "the next good message is answered");
        assert_eq!(peer.recv().await.device_name, "compositeErr");
    }
    // The fourth error closes the connection, after a STATUS saying why.
    peer.send_raw(&bad_crc).await;
    assert_eq!(status(&peer.recv().await).0, 9);
    assert!(status(&peer.recv().await).1.contains("after 4 refused messages"));
    assert!(peer.closed().await);

    // A body size of 2^64 - 1 cannot be skipped: refused, closed; the server goes on.
    let mut huge = good.clone();
    huge[42..50].copy_from_slice(&u64::MAX.to_be_bytes());
    let mut peer = Peer::connect(addr).await;
    peer.send_raw(&huge[..HEADER_SIZE]).await;
    assert_eq!(status(&peer.recv().await).0, 8);
    assert!(peer.closed().await);
    // An oversized body within the discard limit is dropped unread.
    let mut big = good[..HEADER_SIZE].to_vec();
    big[42..50].copy_from_slice(&(3u64 << 20).to_be_bytes());
    big.extend(std::iter::repeat_n(0u8, 3 << 20));
    let mut peer = Peer::connect(addr).await;
    peer.send_raw(&big).await;
    assert_eq!(status(&peer.recv().await).0, 8);
    peer.send_raw(&good).await;
    assert_eq!(peer.recv().await.device_name, "compositeCorr");
    assert_eq!(peer.recv().await.device_name, "compositeErr");

    // Refusals of frames: over-long and unknown devices, no tracker, no model.
    let frame = |device: &str, metadata| message(2, device, metadata, Content::Transform(transform(&reported)));
    peer.send(&frame("ReferenceToTracker", vec![])).await;
    let (c, text) = status(&peer.recv().await);
    assert!(c == 10 && text.contains("--igtl-map ReferenceToTracker=TOOL,CORR_NAME,ERR_NAME"), "{text}");
    peer.send(&frame("nope", vec![])).await;
    let (c, text) = status(&peer.recv().await);
    assert!(c == 4 && text.contains("\"nope\""), "{text}");
    peer.send(&frame("composite", vec![MetadataEntry::text("tracker", "idle")])).await;
    let (c, text) = status(&peer.recv().await);
    assert_eq!(c, 4, "{text}");
    peer.send(&frame("composite", vec![MetadataEntry::text("TransformStatus", "INVALID")])).await;
    assert_eq!(status(&peer.recv().await).0, 13);
    let mut not_rotation = transform(&reported);
    not_rotation.matrix[0] = 2.0;
    peer.send(&message(1, "composite", vec![], Content::Transform(not_rotation))).await;
    let (c, text) = status(&peer.recv().await);
    assert!(c == 0 && text.contains("pose.rotation"), "{text}");
    // None of those counted as errors of the connection.
    peer.send_raw(&good).await;
    assert_eq!(peer.recv().await.device_name, "compositeCorr");
}

#[tokio::test]
async fn reply_names_come_from_the_map() {
    let app = app_with_igtl(|c| {
        c.devices = vec!["ReferenceToTracker=composite,RefCorr,RefErr".parse().unwrap()];
        c.tracker = None;
    })
    .await;
    tracker_with_active(&app, "certus", &read_json("reference/table3-model.json")).await;
    let (reported, _) = reported_pose();
    let mut peer = Peer::connect(app.igtl.unwrap()).await;
    let t = Content::Transform(transform(&reported));
    peer.send(&message(2, "ReferenceToTracker", vec![], t.clone())).await;
    assert!(status(&peer.recv().await).1.contains("--igtl-tracker"), "no tracker given");
    peer.send(&message(2, "ReferenceToTracker", vec![MetadataEntry::text("tracker", "certus")], t)).await;
    assert_eq!(peer.recv().await.device_name, "RefCorr");
    assert_eq!(peer.recv().await.device_name, "RefErr");
}

#[tokio::test]
async fn a_map_to_a_missing_tool_or_a_remote_listener_without_allow_list_does_not_start() {
    let dir = tempfile::tempdir().unwrap();
    let mut config = trackerr_server::config::Config::for_tests(dir.path().join("t.db"));
    let mut igtl = IgtlConfig::new("127.0.0.1:0");
    igtl.devices = vec!["Stylus=no-such-tool".parse().unwrap()];
    config.igtl = Some(igtl);
    let err = trackerr_server::app::Application::build(config).await.err().expect("refused");
    assert!(err.to_string().contains("no-such-tool"), "{err}");

    let err = Service::bind(IgtlConfig::new("0.0.0.0:0")).await.err().expect("refused");
    assert!(err.contains("--igtl-allow-remote") && err.contains("--igtl-allow"), "{err}");
    let mut remote = IgtlConfig::new("0.0.0.0:0");
    remote.allow_remote = true;
    assert!(Service::bind(remote.clone()).await.is_err(), "the flag alone is not enough");
    remote.allow = vec!["192.168.1.0/24".parse().unwrap()];
    let service = Service::bind(remote).await.unwrap();
    assert!(service.describe().contains("no authentication"), "{}", service.describe());
}

#[tokio::test]
async fn the_proxy_relays_upstream_adds_answers_and_reconnects() {
    let upstream = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let up_addr = upstream.local_addr().unwrap();
    let app = app_with_igtl(|c| c.upstream = Some(up_addr.to_string())).await;
    tracker_with_active(&app, "certus", &read_json("reference/table3-model.json")).await;
    let (reported, _) = reported_pose();
    let frame = encode(&message(1, "composite", vec![], Content::Transform(transform(&reported)))).unwrap();
    let other = encode(&message(1, "Other", vec![], Content::Transform(transform(&reported)))).unwrap();

    for round in 0..2 {
        // trackerr connects (again, after the upstream went away).
        let (stream, _) = tokio::time::timeout(Duration::from_secs(10), upstream.accept()).await.unwrap().unwrap();
        let mut plus = Peer { stream, framer: Framer::new(Default::default()) };
        let mut slicer = Peer::connect(app.igtl.unwrap()).await;
        tokio::time::sleep(Duration::from_millis(100)).await; // subscribed before the stream starts
        plus.send_raw(&frame).await;
        plus.send_raw(&other).await;
        let (_, raw) = slicer.recv_raw().await.unwrap();
        assert_eq!(raw, frame, "round {round}: the upstream frame, unchanged");
        let corr = slicer.recv().await;
        let err = slicer.recv().await;
        assert_eq!((corr.device_name.as_str(), err.device_name.as_str()), ("compositeCorr", "compositeErr"));
        let body = json!({"tool": "composite", "pose": pose_json(&pose_of(&transform(&reported)))});
        assert_same_as_http(&app, body, &corr, &err).await;
        let (_, raw) = slicer.recv_raw().await.unwrap();
        assert_eq!(raw, other, "a device that is no tool passes untouched");
        // What the client sends goes upstream.
        let command = message(1, "CMD", vec![], Content::String(StringContent { encoding: 3, bytes: b"hi".to_vec() }));
        slicer.send(&command).await;
        assert_eq!(plus.recv().await, command);
        drop(plus); // the upstream goes away
    }
}

#[tokio::test]
async fn a_client_that_stops_mid_message_is_dropped_and_others_are_served() {
    let app = app_with_igtl(|c| {
        c.partial_timeout = Duration::from_millis(300);
        c.max_connections = 2;
    })
    .await;
    tracker_with_active(&app, "certus", &read_json("reference/table3-model.json")).await;
    let (reported, _) = reported_pose();
    let good = encode(&message(1, "composite", vec![], Content::Transform(transform(&reported)))).unwrap();
    let addr = app.igtl.unwrap();
    // Two connections take both slots: one silent between messages, one stalled mid-message.
    let mut silent = Peer::connect(addr).await;
    let mut stalled = Peer::connect(addr).await;
    stalled.send_raw(&good[..30]).await;
    assert!(stalled.closed().await, "dropped after the partial timeout");
    // Its slot is free again (once its task has ended: a client refused for
    // want of a slot is closed at once, so try a few times).
    let mut answered = false;
    for _ in 0..20 {
        let mut next = Peer::connect(addr).await;
        let sent = next.stream.write_all(&good).await.is_ok();
        if let Some((m, _)) = next.recv_raw().await.filter(|_| sent) {
            assert_eq!(m.device_name, "compositeCorr");
            answered = true;
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(answered, "a new client gets the freed slot");
    // The silent client stays and is answered.
    silent.send_raw(&good).await;
    assert_eq!(silent.recv().await.device_name, "compositeCorr");
}

#[tokio::test]
async fn a_proxy_client_that_does_not_read_holds_back_neither_upstream_nor_the_others() {
    let upstream = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let app = app_with_igtl(|c| c.upstream = Some(upstream.local_addr().unwrap().to_string())).await;
    let (stream, _) = tokio::time::timeout(Duration::from_secs(10), upstream.accept()).await.unwrap().unwrap();
    let mut plus = stream;
    let _stuck = Peer::connect(app.igtl.unwrap()).await; // connected, never reads
    let mut reader = Peer::connect(app.igtl.unwrap()).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    // 5,000 messages of 1 kB (no tool of their name: relayed only), more than
    // the stuck client's socket buffers and its 1024 queued messages hold.
    let big = |i: u32| {
        let bytes = format!("{i:0>1000}").into_bytes();
        message(1, "Other", vec![], Content::String(StringContent { encoding: 3, bytes }))
    };
    let writer = tokio::spawn(async move {
        for i in 0..5_000 {
            plus.write_all(&encode(&big(i)).unwrap()).await.unwrap();
        }
        plus
    });
    // Well within the 5 s after which a client that does not read is dropped:
    // the stuck client never held the stream back, it only missed messages.
    let plus = tokio::time::timeout(Duration::from_secs(4), writer).await.expect("upstream is not held back").unwrap();
    // The reading client gets the last frame (it may miss some if it fell behind too).
    loop {
        let m = reader.recv().await;
        if m == big(4_999) {
            break;
        }
    }
    drop(plus);
}
