//! Robustness of every importer: random bytes and mutated valid files (bit
//! flips, truncation, byte insertions, overwritten header words) of the
//! conformance recordings (C3D, n3d, PLUS) and of small valid CSV/JSON
//! inputs (the CSV layouts, NDI CSV, OptiTrack, Vicon), fed to every
//! format. `parse` must return `Ok` or a clean `Err`, never panic (proptest
//! reports a panic as a failure), every `Ok` must be self-consistent, and
//! the same body streamed in small chunks (`parse_reader`) gives the same result.

use proptest::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::OnceLock;
use trackerr_core::Vec3;
use trackerr_core::tool::{Marker, Tool};
use trackerr_server::import::{Format, ImportError, Limits, Options, ParsedSession, parse_reader, parse_with};

fn data(rel: &str) -> Vec<u8> {
    std::fs::read(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../testdata").join(rel)).unwrap()
}

/// Valid inputs of every format, as (format, bytes).
fn seeds() -> &'static [(Format, Vec<u8>)] {
    static SEEDS: OnceLock<Vec<(Format, Vec<u8>)>> = OnceLock::new();
    SEEDS.get_or_init(|| {
        let text = |s: &str| s.as_bytes().to_vec();
        vec![
            (Format::C3d, data("optotrak-probe/probing_acromion.c3d")),
            (Format::C3d, data("c3d-samples/Sample02/pc_int.c3d")),
            (Format::C3d, data("c3d-samples/Sample02/sgi_real.c3d")),
            (Format::C3d, data("c3d-samples/Sample02/dec_real.c3d")),
            (Format::N3d, data("optotrak-probe/probing_olecrane.n3d")),
            (Format::CsvWide, text("frame,time,A_x,A_y,A_z,B_x,B_y,B_z\n0,0.0,1,2,3,,,\n1,0.1,1.5,2.5,3.5,4,5,6\n")),
            (Format::CsvLong, text("frame,time,marker,x,y,z\n0,0.0,A,1,2,3\n0,0.0,B,4,5,6\n1,0.1,C,7,8,9\n")),
            (
                Format::CsvPoses,
                text("frame,time,m00,m01,m02,m03,m10,m11,m12,m13,m20,m21,m22,m23,m30,m31,m32,m33\n0,0,1,0,0,5,0,1,0,6,0,0,1,7,0,0,0,1\n1,0.1,0,-1,0,5,1,0,0,6,0,0,1,7,0,0,0,1\n"),
            ),
            (
                Format::Json,
                text(r#"{"kind":"markers","frame_rate_hz":30,"markers":["A","C"],"frames":[{"t":0,"positions":[[1,2,3],null]},{"t":0.1,"positions":[null,[4,5,6]]}]}"#),
            ),
            (
                Format::Json,
                text(r#"{"kind":"poses","frames":[{"t":0,"matrix":[[1,0,0,1],[0,1,0,2],[0,0,1,3],[0,0,0,1]]}]}"#),
            ),
            (Format::Plus, data("plus-sequences/SyntheticTrackerBuffer20.igs.mha")),
            (
                Format::NdiCsv,
                text(
                    "#Tools,ToolInfo,Frame#,PortHandle,Face#,TransformStatus,Q0,Qx,Qy,Qz,Tx,Ty,Tz,Error,Markers\r\n\
                     1,8700340 s/n:34801403,10,Port:1,0,OK,1,0,0,0,1,2,3,0.1,0\r\n\
                     1,8700340 s/n:34801403,11,Port:1,0,Missing,,,,,,,,,0\r\n\
                     1,8700340 s/n:34801403,12,Port:1,0,OK,0.7071067811865476,0.7071067811865476,0,0,1,2,3,0.2,0\r\n",
                ),
            ),
            (
                Format::Optitrack,
                text(
                    "Format Version,1.23,Take Name,t,Capture Frame Rate,120,Export Frame Rate,120,Length Units,Millimeters\n\n\
                     ,Type,Marker,Marker,Marker,Marker,Marker,Marker\n,Name,s:A,s:A,s:A,s:B,s:B,s:B\n,ID,1,1,1,2,2,2\n\
                     ,,Position,Position,Position,Position,Position,Position\nFrame,Time (Seconds),X,Y,Z,X,Y,Z\n\
                     0,0.000,1,2,3,,,\n1,0.008,1.5,2.5,3.5,4,5,6\n",
                ),
            ),
            (
                Format::Vicon,
                text(
                    "Trajectories\n100\n,,s:A,,,s:B,,\nFrame,Sub Frame,X,Y,Z,X,Y,Z\n,,mm,mm,mm,mm,mm,mm\n\
                     1,0,1,2,3,,,\n2,0,1.5,2.5,3.5,4,5,6\n",
                ),
            ),
        ]
    })
}

/// A tool knowing the optotrak labels, Sample02's first labels and A, B, C
/// (so mutated files still reach the per-frame code).
fn tool() -> &'static Tool {
    static TOOL: OnceLock<Tool> = OnceLock::new();
    TOOL.get_or_init(|| {
        let mut ids: Vec<String> =
            ["A", "B", "C", "RFT1", "RSK1", "RTH1", "LFT1"].iter().map(|s| s.to_string()).collect();
        let c3d = data("optotrak-probe/probing_acromion.c3d");
        ids.extend(trackerr_server::import::c3d::C3dPoints::new(&c3d).unwrap().labels);
        let markers = ids
            .into_iter()
            .enumerate()
            .map(|(k, id)| Marker { id, position: Vec3::new(k as f64, (k * k) as f64, 0.5), normal: None })
            .collect();
        Tool::new("robust", markers, None, BTreeMap::new()).unwrap()
    })
}

/// The 41-marker tool of the optotrak labels (N3D maps marker k to tool
/// marker k, so its count must match the recordings').
fn tool41() -> &'static Tool {
    static TOOL: OnceLock<Tool> = OnceLock::new();
    TOOL.get_or_init(|| {
        let c3d = data("optotrak-probe/probing_acromion.c3d");
        let markers = trackerr_server::import::c3d::C3dPoints::new(&c3d)
            .unwrap()
            .labels
            .into_iter()
            .enumerate()
            .map(|(k, id)| Marker { id, position: Vec3::new(k as f64, (k * k) as f64, 0.5), normal: None })
            .collect();
        Tool::new("robust-41", markers, None, BTreeMap::new()).unwrap()
    })
}

/// The tool a seed of `format` is parsed with.
fn tool_for(format: Format) -> &'static Tool {
    if format == Format::N3d { tool41() } else { tool() }
}

/// Parses as `format`, with the PLUS seed's transform named (a PLUS file
/// without `transform=` stops at the first check).
fn parse_as(format: Format, bytes: &[u8], tool: Option<&Tool>) -> Result<ParsedSession, ImportError> {
    let options = Options { transform: (format == Format::Plus).then(|| "ToolToTracker".into()), ..Options::default() };
    parse_with(format, bytes, tool, &options, &Limits::default())
}

/// Parses with every format; checks the invariants of every success.
fn parse_all(bytes: &[u8]) {
    for f in Format::ALL {
        for t in [Some(tool()), Some(tool41()), None] {
            let whole = parse_as(f, bytes, t);
            if let Ok(s) = &whole {
                check(s);
            }
            // A streamed body (chunks of any size, lines straddling them) parses the same.
            for chunk in [1, 7, 64] {
                let options =
                    Options { transform: (f == Format::Plus).then(|| "ToolToTracker".into()), ..Options::default() };
                let streamed =
                    parse_reader(f, std::io::BufReader::with_capacity(chunk, bytes), t, &options, &Limits::default());
                assert_eq!(format!("{streamed:?}"), format!("{whole:?}"), "{f} in chunks of {chunk}");
            }
        }
    }
}

/// A successful parse is self-consistent.
fn check(s: &ParsedSession) {
    match s {
        ParsedSession::Markers { frames, marker_ids, .. } => {
            let frames = &frames.to_frames();
            assert!(!frames.is_empty());
            assert_eq!(marker_ids.len(), frames.n_markers);
            assert_eq!(frames.positions.len(), frames.len() * frames.n_markers);
            assert_eq!(frames.seen.len(), frames.positions.len());
            assert!(frames.seen.iter().any(|s| *s));
            assert!(frames.times.iter().all(|t| t.is_finite()));
            for (p, seen) in frames.positions.iter().zip(&frames.seen) {
                assert!(!seen || p.iter().all(|c| c.is_finite()));
            }
        }
        ParsedSession::Poses { frames, last_rows, .. } => {
            assert!(!frames.poses.is_empty());
            assert_eq!(frames.times.len(), frames.poses.len());
            assert_eq!(last_rows.len(), frames.poses.len());
            // Within the loosest importer's tolerance (PLUS: real blocks are orthonormal to ~5e-4).
            let tol = trackerr_server::import::plus::ROTATION_TOLERANCE;
            assert!(frames.poses.iter().all(|p| trackerr_core::geometry::is_rotation(&p.rotation, tol)));
        }
    }
}

/// One mutation of a seed.
#[derive(Debug, Clone)]
enum Mutation {
    /// Flip bit `bit` of byte `at` (positions taken modulo the length).
    Flip { at: usize, bit: u8 },
    /// Keep only the first `len` bytes.
    Truncate { len: usize },
    /// Insert `bytes` at `at`.
    Insert { at: usize, bytes: Vec<u8> },
    /// Overwrite two bytes at `at` within the first 2 KiB (C3D header and
    /// parameter words, N3D header).
    Word { at: usize, value: u16 },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Mutation::Flip { at, bit }),
        any::<usize>().prop_map(|len| Mutation::Truncate { len }),
        (any::<usize>(), proptest::collection::vec(any::<u8>(), 1..8))
            .prop_map(|(at, bytes)| Mutation::Insert { at, bytes }),
        (0usize..2048, any::<u16>()).prop_map(|(at, value)| Mutation::Word { at, value }),
    ]
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let n = bytes.len();
    match m {
        Mutation::Flip { at, bit } if n > 0 => bytes[at % n] ^= 1 << bit,
        Mutation::Truncate { len } => bytes.truncate(len % (n + 1)),
        Mutation::Insert { at, bytes: ins } => {
            let at = at % (n + 1);
            bytes.splice(at..at, ins.iter().copied());
        }
        Mutation::Word { at, value } if n >= 2 => {
            let at = at % (n - 1);
            bytes[at..at + 2].copy_from_slice(&value.to_le_bytes());
        }
        _ => {}
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4096, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..1500)) {
        parse_all(&bytes);
    }

    #[test]
    fn random_text_never_panics(text in "[0-9a-zA-Z_,.\\-+e\n\r \"\\[\\]{}:nul]{0,400}") {
        parse_all(text.as_bytes());
        let with_header = format!("frame,time,A_x,A_y,A_z\n{text}");
        parse_all(with_header.as_bytes());
        let long = format!("frame,time,marker,x,y,z\n{text}");
        parse_all(long.as_bytes());
    }

}

proptest! {
    #![proptest_config(ProptestConfig { cases: 20000, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_files_never_panic(
        seed in 0usize..14,
        mutations in proptest::collection::vec(mutation(), 1..6),
    ) {
        let (format, original) = &seeds()[seed];
        let mut bytes = original.clone();
        for m in &mutations {
            apply(&mut bytes, m);
        }
        // The own format with the tool, the most likely to get deep.
        if let Ok(s) = parse_as(*format, &bytes, Some(tool_for(*format))) {
            check(&s);
        }
        if bytes.len() < 20_000 {
            parse_all(&bytes);
        }
    }
}

#[test]
fn seeds_parse() {
    // Every format has a seed, and the mutation test draws from all of them.
    assert_eq!(seeds().len(), 14);
    for f in Format::ALL {
        assert!(seeds().iter().any(|(g, _)| *g == f), "no seed of {f}");
    }
    for (f, bytes) in seeds() {
        let s = parse_as(*f, bytes, Some(tool_for(*f))).unwrap_or_else(|e| panic!("{f}: {e}"));
        check(&s);
    }
}
