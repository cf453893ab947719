//! One synthesized pivot recording and writers of it in every upload format
//! (docs/api.md, "Sessions"), so that the end-to-end tests can check that each
//! format imports and calibrates to the same tip and divot as the JSON
//! document of the same recording.
//!
//! The writers follow each format's layout as the importers document it
//! (`server/src/import/*.rs`); they are the tests' own, independent of the
//! importers' code. Every number is printed with Rust's shortest round-trip
//! formatting, so a parser that reads it back gets the same `f64`.

use serde_json::{Value, json};
use std::fmt::Write as _;

/// A tool pivoted about a fixed divot: its marker ids and positions (tool
/// frame, mm), tip and divot, and per frame a time and the tool-to-tracker
/// pose (row-major 4×4). Marker `k` of frame `j` is hidden when
/// [`PivotRecording::hidden`] says so.
#[derive(Debug, Clone)]
pub struct PivotRecording {
    /// Marker ids, in tool order.
    pub ids: Vec<String>,
    /// Marker positions in the tool frame, mm.
    pub positions: Vec<[f64; 3]>,
    /// Tip in the tool frame, mm.
    pub tip: [f64; 3],
    /// Divot in the tracker frame, mm.
    pub divot: [f64; 3],
    /// Frame times, s.
    pub times: Vec<f64>,
    /// Tool-to-tracker poses, row-major 4×4.
    pub poses: Vec<[f64; 16]>,
}

/// `R_z(a) · R_x(b)`, row-major.
fn rotation(a: f64, b: f64) -> [[f64; 3]; 3] {
    let (ca, sa, cb, sb) = (a.cos(), a.sin(), b.cos(), b.sin());
    [[ca, -sa * cb, sa * sb], [sa, ca * cb, -ca * sb], [0.0, sb, cb]]
}

impl PivotRecording {
    /// `frames` poses of a 4-marker tool (ids `A`–`D`, normals along +z)
    /// swept about the divot: azimuth over a full turn, tilt 10°–35°.
    pub fn synthesize(frames: usize) -> Self {
        let tip = [0.0, -160.0, 0.0];
        let divot = [-235.0, -140.0, -2206.0];
        let mut poses = Vec::with_capacity(frames);
        let mut times = Vec::with_capacity(frames);
        for j in 0..frames {
            let u = j as f64 / frames as f64;
            let r = rotation(std::f64::consts::TAU * u, (10.0 + 25.0 * (3.0 * u).sin().abs()).to_radians());
            // translation = divot − R · tip
            let t: Vec<f64> = (0..3).map(|i| divot[i] - (0..3).map(|c| r[i][c] * tip[c]).sum::<f64>()).collect();
            poses.push([
                r[0][0], r[0][1], r[0][2], t[0], r[1][0], r[1][1], r[1][2], t[1], r[2][0], r[2][1], r[2][2], t[2], 0.0,
                0.0, 0.0, 1.0,
            ]);
            times.push(j as f64 / 60.0);
        }
        Self {
            ids: ["A", "B", "C", "D"].map(String::from).to_vec(),
            positions: vec![[-30.0, 40.0, 0.0], [30.0, 40.0, 0.0], [-20.0, 0.0, 5.0], [10.0, -40.0, 0.0]],
            tip,
            divot,
            times,
            poses,
        }
    }

    /// The tool JSON (`POST /tools`) named `name`.
    pub fn tool_json(&self, name: &str) -> Value {
        let markers: Vec<Value> = self
            .ids
            .iter()
            .zip(&self.positions)
            .map(|(id, p)| json!({"id": id, "position": p, "normal": [0.0, 0.0, 1.0]}))
            .collect();
        json!({"name": name, "units": "mm", "tip": self.tip, "markers": markers})
    }

    /// Whether marker `k` is hidden in frame `j` (one marker in turn, every
    /// fifth frame).
    pub fn hidden(&self, j: usize, k: usize) -> bool {
        j.is_multiple_of(5) && (j / 5) % self.ids.len() == k
    }

    /// Marker `k` in the tracker frame at frame `j`, mm.
    pub fn marker(&self, j: usize, k: usize) -> [f64; 3] {
        let (m, p) = (&self.poses[j], &self.positions[k]);
        [0, 1, 2].map(|r| m[4 * r] * p[0] + m[4 * r + 1] * p[1] + m[4 * r + 2] * p[2] + m[4 * r + 3])
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// Whether there is no frame.
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// The `json` markers document.
    pub fn json_markers(&self) -> Value {
        let frames: Vec<Value> = (0..self.len())
            .map(|j| {
                let positions: Vec<Value> = (0..self.ids.len())
                    .map(|k| if self.hidden(j, k) { Value::Null } else { json!(self.marker(j, k)) })
                    .collect();
                json!({"t": self.times[j], "positions": positions})
            })
            .collect();
        json!({"kind": "markers", "markers": self.ids, "frames": frames})
    }

    /// The `json` poses document.
    pub fn json_poses(&self) -> Value {
        let frames: Vec<Value> = self
            .poses
            .iter()
            .zip(&self.times)
            .map(|(m, t)| json!({"t": t, "matrix": [&m[0..4], &m[4..8], &m[8..12], &m[12..16]]}))
            .collect();
        json!({"kind": "poses", "frames": frames})
    }
}

/// The unit quaternion `(w, x, y, z)` of a row-major pose's rotation block.
pub fn quaternion(m: &[f64; 16]) -> [f64; 4] {
    trackerr_core::geometry::quaternion_of(&trackerr_core::geometry::Mat3::new(
        m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10],
    ))
}

/// A PLUS sequence metafile (`.mha`) of the poses as `StylusToTracker`, with
/// a `ReferenceToTracker` at identity, CRLF line ends and no pixels.
pub fn plus_mha(rec: &PivotRecording) -> Vec<u8> {
    let mut s = String::from(
        "ObjectType = Image\r\nNDims = 3\r\nBinaryData = True\r\nBinaryDataByteOrderMSB = False\r\nCompressedData = False\r\n",
    );
    let _ = write!(s, "DimSize = 0 0 {}\r\nElementType = MET_UCHAR\r\n", rec.len());
    for (j, (m, t)) in rec.poses.iter().zip(&rec.times).enumerate() {
        let matrix: Vec<String> = m.iter().map(|v| v.to_string()).collect();
        let _ = write!(s, "Seq_Frame{j:04}_StylusToTrackerTransform = {} \r\n", matrix.join(" "));
        let _ = write!(s, "Seq_Frame{j:04}_StylusToTrackerTransformStatus = OK\r\n");
        let _ = write!(s, "Seq_Frame{j:04}_ReferenceToTrackerTransform = 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\r\n");
        let _ = write!(s, "Seq_Frame{j:04}_Timestamp = {t}\r\n");
    }
    s.push_str("ElementDataFile = LOCAL\r\n");
    s.into_bytes()
}

/// A Vicon Nexus trajectories CSV (a `Devices` section first, then
/// `Trajectories`, the rate, `Subject:Marker` names, the coordinates row, the
/// units row and the data; hidden markers are empty cells).
pub fn vicon(rec: &PivotRecording, rate_hz: f64) -> String {
    let mut s =
        String::from("Devices\n1000\n,,Force Plate 1 - Force,,\nFrame,Sub Frame,Fx,Fy,Fz\n,,N,N,N\n1,0,0,0,0\n\n");
    let _ = write!(s, "Trajectories\n{rate_hz}\n,,");
    let names: Vec<String> = rec.ids.iter().map(|id| format!("pointer:{id},,,")).collect();
    let _ = writeln!(s, "{}", names.join(""));
    let _ = writeln!(s, "Frame,Sub Frame{}", ",X,Y,Z".repeat(rec.ids.len()));
    let _ = writeln!(s, ",{}", ",mm,mm,mm".repeat(rec.ids.len()));
    for j in 0..rec.len() {
        let _ = write!(s, "{},0", j + 1);
        marker_cells(&mut s, rec, j, "");
        s.push('\n');
    }
    s
}

/// Frame `j`'s markers as `,x,y,z` cells (each after a `,STATE` cell when
/// `state` is not empty), a hidden one as empty cells (and state `Missing`).
fn marker_cells(s: &mut String, rec: &PivotRecording, j: usize, state: &str) {
    for k in 0..rec.ids.len() {
        match (rec.hidden(j, k), state.is_empty()) {
            (true, true) => s.push_str(",,,"),
            (true, false) => s.push_str(",Missing,,,"),
            (false, with_state) => {
                if !with_state {
                    let _ = write!(s, ",{state}");
                }
                let p = rec.marker(j, k);
                let _ = write!(s, ",{},{},{}", p[0], p[1], p[2]);
            }
        }
    }
}

/// An OptiTrack Motive CSV (format 1.23, millimetres): the settings line, a
/// blank line, the Type, Name, ID, Parent and Rotation/Position rows, the
/// column names and the data (row names in the second cell, as Motive
/// writes them), with a rigid body's pose columns before the labelled
/// markers `pointer:A`…; hidden markers are empty cells.
pub fn optitrack(rec: &PivotRecording, rate_hz: f64) -> String {
    let n = rec.ids.len();
    let mut s = format!(
        "Format Version,1.23,Take Name,pivot,Capture Frame Rate,{rate_hz},Export Frame Rate,{rate_hz},\
         Capture Start Time,2026-12-20 10.00.00.000 AM,Total Frames in Take,{frames},Total Exported Frames,{frames},\
         Rotation Type,Quaternion,Length Units,Millimeters,Coordinate Space,Global\n\n",
        frames = rec.len()
    );
    let _ = writeln!(
        s,
        ",Type,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body,Rigid Body{}",
        ",Marker,Marker,Marker".repeat(n)
    );
    let markers: String = rec.ids.iter().map(|id| format!(",pointer:{id},pointer:{id},pointer:{id}")).collect();
    let _ = writeln!(s, ",Name,pointer,pointer,pointer,pointer,pointer,pointer,pointer{markers}");
    let ids: String = (0..n).map(|k| format!(",{k},{k},{k}")).collect();
    let _ = writeln!(s, ",ID,1,1,1,1,1,1,1{ids}");
    let _ = writeln!(s, ",Parent,,,,,,,{}", ",pointer,pointer,pointer".repeat(n));
    let _ = writeln!(
        s,
        ",,Rotation,Rotation,Rotation,Rotation,Position,Position,Position{}",
        ",Position,Position,Position".repeat(n)
    );
    let _ = writeln!(s, "Frame,Time (Seconds),X,Y,Z,W,X,Y,Z{}", ",X,Y,Z".repeat(n));
    for j in 0..rec.len() {
        let m = &rec.poses[j];
        let q = quaternion(m);
        let _ = write!(s, "{j},{},{},{},{},{},{},{},{}", rec.times[j], q[1], q[2], q[3], q[0], m[3], m[7], m[11]);
        marker_cells(&mut s, rec, j, "");
        s.push('\n');
    }
    s
}

/// An NDI CSV export of the recording as one tool (`8700340-34801403`, port
/// handle `0A`): with `markers` its markers' states and positions, otherwise
/// none; frame counter `j` at 60 Hz; every tenth frame's RMS error 0.25 mm,
/// else 0.1; CRLF line ends.
pub fn ndi_csv(rec: &PivotRecording, markers: bool) -> String {
    let mut s = String::from(
        "#Tools,ToolInfo,Frame#,PortHandle,Face#,TransformStatus,Q0,Qx,Qy,Qz,Tx,Ty,Tz,Error,Markers,State,Tx,Ty,Tz\r\n",
    );
    for j in 0..rec.len() {
        let m = &rec.poses[j];
        let q = quaternion(m);
        let error = if j.is_multiple_of(10) { 0.25 } else { 0.1 };
        let n = if markers { rec.ids.len() } else { 0 };
        let _ = write!(
            s,
            "1,8700340-34801403,{j},0A,0,OK,{},{},{},{},{},{},{},{error},{n}",
            q[0], q[1], q[2], q[3], m[3], m[7], m[11]
        );
        if markers {
            marker_cells(&mut s, rec, j, "OK");
        }
        s.push_str("\r\n");
    }
    s
}
