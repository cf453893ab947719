//! The answer to one frame: the corrected pose and the predicted error, by
//! the same code as `POST /trackers/{t}/correct` and `POST /predict`
//! (`crate::http::realtime`), so that both edges give identical numbers.
//!
//! * A TRANSFORM is the tool's pose as the tracker reported it: it is
//!   corrected as docs/method.md §3.8.1 fixes (`/correct` with `pose`).
//! * A POINT holds one frame's marker positions, point names being marker
//!   ids: it is corrected as docs/method.md §3.8 fixes (`/correct` with `markers`).
//!
//! Either way the answer is a TRANSFORM `<device>Corr` of the corrected
//! pose and a POINT `<device>Err` with one point per target (the tool's tip
//! and named targets) at its corrected position, of diameter 2·RMS TRE, the
//! prediction of docs/method.md §6 at the corrected pose with the markers
//! registered (`/predict`). Its metadata holds the figures; on request (the
//! frame's metadata `json`, or `--igtl-json`) a STRING `<device>Err` holds
//! the JSON `/predict` answers.

use super::devices::{Devices, Route};
use super::status::{Refusal, code};
use crate::http::AppState;
use crate::http::realtime::{correct_response, default_targets, predict_response};
use crate::igtl::{Content, ENCODING_UTF8, Message, MetadataEntry, PointElement, StringContent, Transform};
use crate::services::Error;
use std::collections::{BTreeMap, HashMap};
use std::sync::Mutex;
use std::time::{Duration, Instant};
use trackerr_api::model::{CorrectRequest, CorrectResponse, ModelRef, Pose, PredictRequest, PredictResponse, ToolRef};
use trackerr_core::geometry::Vec3;

/// Metadata key naming the tracker of a frame (else `--igtl-tracker`).
pub const TRACKER_KEY: &str = "tracker";
/// Metadata key asking for the STRING of `/predict`'s JSON (`1` or `true`).
pub const JSON_KEY: &str = "json";
/// PLUS's metadata key of a transform's status: a value other than `OK`
/// marks a pose it could not measure, which is not corrected.
pub const TRANSFORM_STATUS_KEY: &str = "TransformStatus";
/// Colour of the error points (red, opaque).
pub const ERR_RGBA: [u8; 4] = [255, 0, 0, 255];
/// Group name of the error points.
pub const ERR_GROUP: &str = "trackerr";
/// How long a device found to be no stored tool is remembered as such, so
/// that a proxied stream of many devices does not query the database per frame.
pub const NOT_A_TOOL_TTL: Duration = Duration::from_secs(1);

/// What to do with one message.
#[derive(Debug)]
pub enum Outcome {
    /// The replies (corrected pose, error, and the STRING on request).
    Replies(Vec<Message>),
    /// Not a frame trackerr answers, or a device that is no stored tool and
    /// has no map entry: a server refuses it, a proxy passes it on untouched.
    NotOurs(Refusal),
    /// A frame trackerr should answer but cannot.
    Refused(Refusal),
}

/// Answers frames with a tracker's active model.
pub struct Answerer {
    state: AppState,
    devices: Devices,
    tracker: Option<String>,
    json: bool,
    not_tools: Mutex<HashMap<String, Instant>>,
}

impl Answerer {
    /// An answerer on `state`, with the device map, the default tracker and
    /// whether every frame gets the STRING.
    pub fn new(state: AppState, devices: Devices, tracker: Option<String>, json: bool) -> Self {
        Answerer { state, devices, tracker, json, not_tools: Mutex::default() }
    }

    /// The answer to `message`.
    pub async fn answer(&self, message: &Message) -> Outcome {
        let frame = match &message.content {
            Content::Transform(t) => Frame::Pose(pose_of(t)),
            Content::Point(points) => match markers_of(points) {
                Ok(markers) => Frame::Markers(markers),
                Err(refusal) => return Outcome::Refused(refusal),
            },
            other => {
                return Outcome::NotOurs(Refusal::new(
                    code::UNKNOWN_INSTRUCTION,
                    "not a frame",
                    format!("trackerr answers TRANSFORM and POINT frames, not {}", other.type_name()),
                ));
            }
        };
        if let Some(status) = metadata(message, TRANSFORM_STATUS_KEY).filter(|s| *s != "OK") {
            return Outcome::NotOurs(Refusal::new(
                code::NOT_READY,
                "not measured",
                format!("{TRANSFORM_STATUS_KEY} is {status:?}: the pose was not measured, so it is not corrected"),
            ));
        }
        let route = match self.devices.route(&message.device_name) {
            Ok(route) => route,
            Err(e) => {
                return Outcome::Refused(Refusal::new(
                    code::CONFIGURATION_ERROR,
                    "device name too long",
                    e.to_string(),
                ));
            }
        };
        if !route.mapped && self.known_not_a_tool(&route.tool) {
            return Outcome::NotOurs(not_a_tool(&route.tool));
        }
        let tool = match self.state.cache.tool(&self.state.db, &route.tool).await {
            Ok(tool) => tool,
            Err(Error::NotFound(_)) if !route.mapped => {
                self.remember_not_a_tool(&route.tool);
                return Outcome::NotOurs(not_a_tool(&route.tool));
            }
            Err(e) => return Outcome::Refused(Refusal::service(&e)),
        };
        let Some(tracker) = metadata(message, TRACKER_KEY).map(str::to_string).or_else(|| self.tracker.clone()) else {
            return Outcome::Refused(Refusal::new(
                code::CONFIGURATION_ERROR,
                "no tracker",
                format!("no tracker: start trackerr with --igtl-tracker NAME or send the metadata key {TRACKER_KEY:?}"),
            ));
        };
        let json = self.json || metadata(message, JSON_KEY).is_some_and(|v| v == "1" || v == "true");
        match self.figures(&tracker, &route, frame).await {
            Ok((corrected, predicted)) => {
                let targets = default_targets(&tool.tool);
                match replies(message, &route, (&tracker, &corrected, &predicted), &targets, json) {
                    Ok(replies) => Outcome::Replies(replies),
                    Err(refusal) => Outcome::Refused(refusal),
                }
            }
            Err(e) => Outcome::Refused(Refusal::service(&e)),
        }
    }

    /// `/correct` of the frame, then `/predict` at the corrected pose with the markers registered.
    async fn figures(
        &self,
        tracker: &str,
        route: &Route,
        frame: Frame,
    ) -> Result<(CorrectResponse, PredictResponse), Error> {
        let (markers, pose) = match frame {
            Frame::Pose(pose) => (None, Some(pose)),
            Frame::Markers(markers) => (Some(markers), None),
        };
        let visible_given = markers.is_some();
        let request = CorrectRequest { tool: route.tool.clone(), markers, pose, model_id: None };
        let corrected = correct_response(&self.state, tracker, &request).await?;
        let visible = visible_given.then(|| corrected.corrected.keys().cloned().collect());
        let request = PredictRequest {
            tool: ToolRef::Name(route.tool.clone()),
            model: ModelRef::model_id(corrected.model_id),
            pose: corrected.pose,
            visible,
            targets: None,
        };
        let predicted = predict_response(&self.state, &request).await?;
        Ok((corrected, predicted))
    }

    fn known_not_a_tool(&self, name: &str) -> bool {
        let mut map = self.not_tools.lock().unwrap_or_else(|e| e.into_inner());
        match map.get(name) {
            Some(at) if at.elapsed() < NOT_A_TOOL_TTL => true,
            Some(_) => {
                map.remove(name);
                false
            }
            None => false,
        }
    }

    fn remember_not_a_tool(&self, name: &str) {
        let mut map = self.not_tools.lock().unwrap_or_else(|e| e.into_inner());
        if map.len() >= 1024 {
            map.retain(|_, at| at.elapsed() < NOT_A_TOOL_TTL);
        }
        if map.len() < 1024 {
            map.insert(name.to_string(), Instant::now());
        }
    }
}

enum Frame {
    Pose(Pose),
    Markers(BTreeMap<String, [f64; 3]>),
}

fn not_a_tool(name: &str) -> Refusal {
    Refusal::new(
        code::NOT_FOUND,
        "not found",
        format!("tool {name:?} not found: store a tool of the device's name, or map it with --igtl-map DEVICE=TOOL"),
    )
}

/// The text of metadata entry `key`, if any.
fn metadata<'a>(message: &'a Message, key: &str) -> Option<&'a str> {
    message.metadata.iter().find(|e| e.key == key).and_then(MetadataEntry::value_str)
}

/// The pose a TRANSFORM holds (rotation by columns, then translation).
fn pose_of(t: &Transform) -> Pose {
    let at = |r: usize, c: usize| f64::from(t.matrix[c * 3 + r]);
    Pose {
        rotation: std::array::from_fn(|r| std::array::from_fn(|c| at(r, c))),
        translation: std::array::from_fn(|r| at(r, 3)),
    }
}

/// The TRANSFORM of a pose, in f32.
fn transform_of(pose: &Pose) -> Transform {
    let mut matrix = [0f32; 12];
    for c in 0..4 {
        for r in 0..3 {
            let v = if c < 3 { pose.rotation[r][c] } else { pose.translation[r] };
            matrix[c * 3 + r] = v as f32;
        }
    }
    Transform { matrix }
}

/// Marker id → position of a POINT frame; each name once, none empty.
fn markers_of(points: &[PointElement]) -> Result<BTreeMap<String, [f64; 3]>, Refusal> {
    let mut markers = BTreeMap::new();
    for p in points {
        let refuse = |why: String| Refusal::new(code::INVALID, "not usable", why);
        if p.name.is_empty() {
            return Err(refuse("a POINT frame's point names are marker ids: one is empty".into()));
        }
        if markers.insert(p.name.clone(), p.position.map(f64::from)).is_some() {
            return Err(refuse(format!("marker {:?} is given twice", p.name)));
        }
    }
    Ok(markers)
}

fn json(value: &impl serde::Serialize) -> String {
    serde_json::to_string(value).unwrap_or_default()
}

/// The replies to `request`: TRANSFORM `corr`, POINT `err` with the figures
/// as metadata (header version 2 at least, the first that carries it), and
/// the STRING when asked.
fn replies(
    request: &Message,
    route: &Route,
    (tracker, corrected, predicted): (&str, &CorrectResponse, &PredictResponse),
    targets: &BTreeMap<String, Vec3>,
    with_json: bool,
) -> Result<Vec<Message>, Refusal> {
    let reply = |device: &str, version: u16, metadata: Vec<MetadataEntry>, content: Content| Message {
        version,
        device_name: device.to_string(),
        timestamp: request.timestamp,
        message_id: if version >= 2 { request.message_id } else { 0 },
        metadata,
        content,
    };
    let pose = corrected.pose.to_core();
    let mut points = Vec::with_capacity(predicted.targets.len());
    let mut metadata = vec![
        MetadataEntry::text("tracker", tracker),
        MetadataEntry::text("tool", &route.tool),
        MetadataEntry::text("model", &predicted.model),
        MetadataEntry::text("model_id", &corrected.model_id.to_string()),
        MetadataEntry::text("fre_mm", &json(&corrected.fre_mm)),
        MetadataEntry::text("iterations", &corrected.iterations.to_string()),
        MetadataEntry::text("converged", &corrected.converged.to_string()),
    ];
    if let Some(r) = corrected.pose_residual_mm {
        metadata.push(MetadataEntry::text("pose_residual_mm", &json(&r)));
    }
    if let Some(e) = corrected.expected_fre_mm {
        metadata.push(MetadataEntry::text("expected_fre_mm", &json(&e)));
    }
    for (name, error) in &predicted.targets {
        let Some(local) = targets.get(name) else { continue };
        let at = pose.apply(local);
        points.push(PointElement {
            name: name.clone(),
            group: ERR_GROUP.to_string(),
            rgba: ERR_RGBA,
            position: [at.x as f32, at.y as f32, at.z as f32],
            diameter: (2.0 * error.rms_mm) as f32,
            owner: String::new(),
        });
        metadata.push(MetadataEntry::text(&format!("{name}.bias_mm"), &json(&error.bias_mm)));
        metadata.push(MetadataEntry::text(&format!("{name}.covariance_mm2"), &json(&error.covariance_mm2)));
        metadata.push(MetadataEntry::text(&format!("{name}.rms_mm"), &json(&error.rms_mm)));
    }
    let mut clamped = corrected.clamped_markers.clone();
    clamped.extend(predicted.clamped_markers.iter().filter(|m| !corrected.clamped_markers.contains(m)).cloned());
    let mut warnings = corrected.warnings.clone();
    warnings.extend(predicted.warnings.iter().filter(|w| !corrected.warnings.contains(w)).cloned());
    metadata.push(MetadataEntry::text("clamped_markers", &json(&clamped)));
    metadata.push(MetadataEntry::text("warnings", &json(&warnings)));

    let mut out = vec![
        reply(&route.corr, request.version, Vec::new(), Content::Transform(transform_of(&corrected.pose))),
        reply(&route.err, request.version.max(2), metadata, Content::Point(points)),
    ];
    if with_json {
        let bytes = serde_json::to_vec(predicted).unwrap_or_default();
        if bytes.len() > usize::from(u16::MAX) {
            return Err(Refusal::new(
                code::OVERFLOW,
                "reply too long",
                format!("the prediction's JSON is {} bytes, more than a STRING holds (65535)", bytes.len()),
            ));
        }
        out.push(reply(
            &route.err,
            request.version,
            Vec::new(),
            Content::String(StringContent { encoding: ENCODING_UTF8, bytes }),
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transforms_and_poses_round_trip() {
        let t = Transform { matrix: [0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 10.0, 20.0, 30.0] };
        let pose = pose_of(&t);
        assert_eq!(pose.rotation, [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]);
        assert_eq!(pose.translation, [10.0, 20.0, 30.0]);
        assert_eq!(transform_of(&pose), t);
    }

    #[test]
    fn point_frames_need_distinct_names() {
        let point = |name: &str| PointElement {
            name: name.into(),
            group: String::new(),
            rgba: [0; 4],
            position: [1.0, 2.0, 3.0],
            diameter: 0.0,
            owner: String::new(),
        };
        assert_eq!(markers_of(&[point("P1"), point("P2")]).unwrap()["P2"], [1.0, 2.0, 3.0]);
        assert!(markers_of(&[point("P1"), point("P1")]).unwrap_err().message.contains("twice"));
        assert!(markers_of(&[point("")]).unwrap_err().message.contains("empty"));
    }
}
