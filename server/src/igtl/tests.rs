//! The codec's tests: the CRC check value, framing, every content type in
//! versions 1–3, the fixtures pyigtl packed (`testdata/igtl/`), and property
//! tests that no input panics and that encoding round-trips.

use super::*;
use proptest::prelude::*;
use std::path::PathBuf;

const TS: Timestamp = Timestamp { seconds: 1_700_000_000, fraction: 1 << 30 };

fn message(version: u16, content: Content) -> Message {
    let (message_id, metadata) = if version >= 2 {
        (42, vec![MetadataEntry::text("Unit", "mm"), MetadataEntry::text("Größe", "groß")])
    } else {
        (0, Vec::new())
    };
    Message { version, device_name: "Tool".into(), timestamp: TS, message_id, metadata, content }
}

fn samples() -> Vec<Content> {
    let m: [f32; 12] = std::array::from_fn(|i| i as f32 * 0.5 - 2.0);
    vec![
        Content::Transform(Transform { matrix: m }),
        Content::Position(Position { position: [1.0, 2.0, 3.0], orientation: Orientation::None }),
        Content::Position(Position { position: [1.0, 2.0, 3.0], orientation: Orientation::Xyz([0.0, 0.6, 0.0]) }),
        Content::Position(Position { position: [1.0, 2.0, 3.0], orientation: Orientation::Full([0.0, 0.6, 0.0, 0.8]) }),
        Content::Point(vec![
            PointElement {
                name: "F1".into(),
                group: "Fiducials".into(),
                rgba: [255, 0, 0, 255],
                position: [1.5, -2.5, 3.0],
                diameter: 2.0,
                owner: "Image1".into(),
            },
            PointElement {
                name: "x".repeat(64),
                group: String::new(),
                rgba: [0; 4],
                position: [0.0; 3],
                diameter: 0.0,
                owner: "y".repeat(20),
            },
        ]),
        Content::Point(Vec::new()),
        Content::TData(vec![TDataElement { name: "Stylus".into(), kind: 2, reserved: 0, matrix: m }]),
        Content::Status(Status { code: 1, subcode: -7, error_name: "OK".into(), message: "all well".into() }),
        Content::Status(Status { code: 13, subcode: i64::MIN, error_name: String::new(), message: String::new() }),
        Content::String(StringContent { encoding: ENCODING_US_ASCII, bytes: b"hello".to_vec() }),
        Content::String(StringContent { encoding: ENCODING_UTF8, bytes: "grüß".as_bytes().to_vec() }),
    ]
}

fn decode_one(bytes: &[u8]) -> Message {
    match decode(bytes, &DecoderConfig::default()) {
        Ok(Decoded::Message { message, consumed }) => {
            assert_eq!(consumed, bytes.len());
            message
        }
        other => panic!("expected a message, got {other:?}"),
    }
}

/// Rewrites the CRC after a change to the body, so that the body's parser,
/// not the CRC check, meets the change.
fn fix_crc(bytes: &mut [u8]) {
    if bytes.len() >= HEADER_SIZE {
        let crc = crc64(&bytes[HEADER_SIZE..]);
        bytes[50..58].copy_from_slice(&crc.to_be_bytes());
    }
}

#[test]
fn crc_check_value() {
    assert_eq!(crc64(b"123456789"), 0x6C40_DF5F_0B49_7347);
    assert_eq!(crc64(b""), 0);
}

#[test]
fn every_content_round_trips_in_every_version() {
    for version in 1..=3 {
        for content in samples() {
            let m = message(version, content);
            let bytes = encode(&m).unwrap();
            let header = Header::parse(&bytes).unwrap();
            assert_eq!(header.version, version);
            assert_eq!(header.type_name, m.content.type_name());
            assert_eq!(header.body_size as usize, bytes.len() - HEADER_SIZE);
            assert_eq!(header.crc, crc64(&bytes[HEADER_SIZE..]));
            assert_eq!(decode_one(&bytes), m);
        }
    }
}

#[test]
fn content_sizes_are_the_protocols() {
    let sizes: Vec<usize> =
        samples().iter().map(|c| encode(&message(1, c.clone())).unwrap().len() - HEADER_SIZE).collect();
    // TRANSFORM 48; POSITION 12, 24, 28; POINT 2 × 136, 0; TDATA 70;
    // STATUS 30 + message + NUL; STRING 4 + bytes.
    assert_eq!(sizes, vec![48, 12, 24, 28, 272, 0, 70, 39, 31, 9, 10]);
    assert_eq!(POINT_ELEMENT_SIZE, 136);
    assert_eq!(TDATA_ELEMENT_SIZE, 70);
    assert_eq!(STATUS_FIXED_SIZE, 30);
}

#[test]
fn version_2_body_layout() {
    let m = message(2, Content::String(StringContent { encoding: 3, bytes: b"ab".to_vec() }));
    let bytes = encode(&m).unwrap();
    let body = &bytes[HEADER_SIZE..];
    assert_eq!(&body[0..2], &12u16.to_be_bytes()); // extended header size
    assert_eq!(&body[2..4], &(2u16 + 2 * 8).to_be_bytes()); // metadata header
    let values = "Unit".len() + "mm".len() + "Größe".len() + "groß".len();
    assert_eq!(&body[4..8], &(values as u32).to_be_bytes());
    assert_eq!(&body[8..12], &42u32.to_be_bytes());
    assert_eq!(&body[12..18], &[0, 3, 0, 2, b'a', b'b']);
    assert_eq!(&body[18..20], &2u16.to_be_bytes()); // entry count
    assert_eq!(&body[20..28], &[0, 4, 0, 3, 0, 0, 0, 2]); // "Unit", US-ASCII, 2 bytes
    assert_eq!(&body[28..30], &("Größe".len() as u16).to_be_bytes());
    assert_eq!(&body[30..32], &ENCODING_UTF8.to_be_bytes());
    assert_eq!(body.len(), 36 + values);
    assert!(body.ends_with("UnitmmGrößegroß".as_bytes()));
}

#[test]
fn a_stream_needs_more_until_the_message_is_whole() {
    let a = encode(&message(2, samples().remove(0))).unwrap();
    let b = encode(&message(1, samples().remove(7))).unwrap();
    let stream = [a.clone(), b.clone()].concat();
    for cut in 0..a.len() {
        match decode(&stream[..cut], &DecoderConfig::default()) {
            Ok(Decoded::NeedMore(n)) => {
                let expected = if cut < HEADER_SIZE { HEADER_SIZE - cut } else { a.len() - cut };
                assert_eq!(n, expected, "cut at {cut}");
            }
            other => panic!("cut at {cut}: {other:?}"),
        }
    }
    let Ok(Decoded::Message { consumed, .. }) = decode(&stream, &DecoderConfig::default()) else { panic!() };
    assert_eq!(consumed, a.len());
    assert_eq!(decode_one(&stream[consumed..]), message(1, samples().remove(7)));
}

fn with_body_size(size: u64) -> Vec<u8> {
    let mut bytes = encode(&message(1, samples().remove(0))).unwrap();
    bytes[42..50].copy_from_slice(&size.to_be_bytes());
    bytes
}

#[test]
fn a_body_over_the_bound_is_refused_from_the_header() {
    let header_only = &with_body_size(1 << 21)[..HEADER_SIZE];
    let err = decode(header_only, &DecoderConfig::default()).unwrap_err();
    assert_eq!(err.error, IgtlError::BodyTooLarge { size: 1 << 21, limit: 1 << 20 });
    assert_eq!(err.skip, None);
    assert_eq!(err.header.unwrap().device_name, "Tool");
}

#[test]
fn a_body_size_of_2_to_the_64_minus_1_is_a_clean_error() {
    let bytes = with_body_size(u64::MAX);
    let err = decode(&bytes, &DecoderConfig::default()).unwrap_err();
    assert!(matches!(err.error, IgtlError::BodyTooLarge { size: u64::MAX, .. }), "{err:?}");
    // Even with no bound of our own, the size cannot be held in memory.
    let err = decode(&bytes, &DecoderConfig { max_body: u64::MAX }).unwrap_err();
    assert!(matches!(err.error, IgtlError::BodyTooLarge { size: u64::MAX, .. }), "{err:?}");
    assert_eq!(err.skip, None);
}

#[test]
fn a_bad_crc_is_reported_and_skippable() {
    let mut bytes = encode(&message(2, samples().remove(0))).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    let err = decode(&bytes, &DecoderConfig::default()).unwrap_err();
    assert!(matches!(err.error, IgtlError::BadCrc { .. }), "{err:?}");
    assert_eq!(err.skip, Some(bytes.len()));
}

#[test]
fn an_unknown_type_is_a_distinct_value() {
    let mut bytes = encode(&message(1, samples().remove(0))).unwrap();
    bytes[2..14].copy_from_slice(b"GET_IMAGE\0\0\0");
    let Ok(Decoded::Unknown { header, consumed }) = decode(&bytes, &DecoderConfig::default()) else { panic!() };
    assert_eq!((header.type_name.as_str(), consumed), ("GET_IMAGE", bytes.len()));
}

#[test]
fn unsupported_versions_are_refused() {
    for version in [0u16, 4, u16::MAX] {
        let mut bytes = encode(&message(1, samples().remove(0))).unwrap();
        bytes[0..2].copy_from_slice(&version.to_be_bytes());
        let err = decode(&bytes, &DecoderConfig::default()).unwrap_err();
        assert_eq!(err.error, IgtlError::UnsupportedVersion(version));
        assert_eq!(err.skip, Some(bytes.len()), "framed like any version");
        let header_only = decode(&bytes[..HEADER_SIZE], &DecoderConfig::default()).unwrap_err();
        assert_eq!(header_only.skip, Some(bytes.len()), "refused from the header alone");
        let mut m = message(1, samples().remove(0));
        m.version = version;
        assert_eq!(encode(&m), Err(IgtlError::UnsupportedVersion(version)));
    }
}

#[test]
fn inconsistent_bodies_are_typed_errors() {
    let cases: Vec<(Vec<u8>, &str)> = vec![
        (vec![0; 47], "TRANSFORM"),
        (vec![0; 16], "POSITION"),
        (vec![0; 137], "POINT"),
        (vec![0; 69], "TDATA"),
        (vec![0; 29], "STATUS"),
        (vec![0, 3, 0, 5, b'a'], "STRING"),
        (vec![0, 3], "STRING"),
    ];
    for (content, type_name) in cases {
        let mut bytes = encode(&message(1, samples().remove(0))).unwrap();
        bytes.truncate(HEADER_SIZE);
        bytes[2..14].fill(0);
        bytes[2..2 + type_name.len()].copy_from_slice(type_name.as_bytes());
        bytes[42..50].copy_from_slice(&(content.len() as u64).to_be_bytes());
        bytes.extend_from_slice(&content);
        fix_crc(&mut bytes);
        let err = decode(&bytes, &DecoderConfig::default()).unwrap_err();
        assert!(
            matches!(err.error, IgtlError::Inconsistent { .. } | IgtlError::Truncated { .. }),
            "{type_name}: {err:?}"
        );
        assert_eq!(err.skip, Some(bytes.len()), "{type_name}");
    }
}

#[test]
fn inconsistent_metadata_is_a_typed_error() {
    let good = encode(&message(2, samples().remove(0))).unwrap();
    // Body offsets: 0 extended header size, 2 metadata header size, 4 metadata size.
    let edits: [(usize, &[u8]); 4] = [
        (0, &[0, 11]),         // extended header below 12 bytes
        (2, &[0, 17]),         // metadata header not 2 + 8 × count
        (4, &[0, 0, 0, 99]),   // metadata size not the entries' sum
        (4, &[0xff, 0, 0, 0]), // metadata larger than the body
    ];
    for (at, patch) in edits {
        let mut bytes = good.clone();
        bytes[HEADER_SIZE + at..HEADER_SIZE + at + patch.len()].copy_from_slice(patch);
        fix_crc(&mut bytes);
        let err = decode(&bytes, &DecoderConfig::default()).unwrap_err();
        assert!(matches!(err.error, IgtlError::Inconsistent { .. }), "offset {at}: {err:?}");
        assert_eq!(err.skip, Some(bytes.len()));
    }
}

#[test]
fn version_1_cannot_carry_metadata_or_an_id() {
    let mut m = message(2, samples().remove(0));
    m.version = 1;
    assert!(matches!(encode(&m), Err(IgtlError::Inconsistent { .. })));
    m.metadata.clear();
    assert!(matches!(encode(&m), Err(IgtlError::Inconsistent { .. })));
    m.message_id = 0;
    assert!(encode(&m).is_ok());
}

#[test]
fn fields_too_long_are_refused_by_the_encoder() {
    let mut m = message(1, samples().remove(0));
    m.device_name = "d".repeat(21);
    assert_eq!(encode(&m), Err(IgtlError::TooLong { what: "device name", len: 21, max: 20 }));
    m.device_name = "d".repeat(20);
    assert_eq!(decode_one(&encode(&m).unwrap()), m);
    let m = message(1, Content::String(StringContent { encoding: 3, bytes: vec![b'a'; 65536] }));
    assert!(matches!(encode(&m), Err(IgtlError::TooLong { what: "STRING", .. })));
    let status = Status { code: 1, subcode: 0, error_name: String::new(), message: "a\0b".into() };
    assert!(encode(&message(1, Content::Status(status))).is_err());
}

#[test]
fn timestamp_in_seconds() {
    assert_eq!(TS.as_secs_f64(), 1_700_000_000.25);
}

// ---- pyigtl's fixtures (scripts/igtl-fixtures.py, testdata/igtl/SOURCE.md) ----

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../testdata/igtl")
}

fn f32s(v: &serde_json::Value) -> Vec<f32> {
    v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect()
}

fn str_of<'a>(v: &'a serde_json::Value, key: &str) -> &'a str {
    v[key].as_str().unwrap()
}

#[test]
fn pyigtl_fixtures_decode_to_the_values_written_and_re_encode_to_their_bytes() {
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixtures().join("manifest.json")).unwrap()).unwrap();
    let cases = manifest["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 8);
    let mut versions = std::collections::BTreeSet::new();
    for case in cases {
        let file = str_of(case, "file");
        let bytes = std::fs::read(fixtures().join(file)).unwrap();
        let header = Header::parse(&bytes).unwrap();
        assert_eq!(header.version as u64, case["version"].as_u64().unwrap(), "{file}");
        assert_eq!(header.type_name, str_of(case, "type"), "{file}");
        assert_eq!(header.device_name, str_of(case, "device_name"), "{file}");
        assert_eq!(header.timestamp.seconds as u64, case["seconds"].as_u64().unwrap(), "{file}");
        assert_eq!(header.timestamp.fraction as u64, case["fraction"].as_u64().unwrap(), "{file}");
        assert_eq!(header.body_size, case["body_size"].as_u64().unwrap(), "{file}");
        assert_eq!(format!("{:016x}", header.crc), str_of(case, "crc"), "{file}");
        let content = &case["content"];
        if str_of(content, "kind") == "REFUSED" {
            // pyigtl's POSITION (a POINT element with a quaternion) is not the
            // protocol's 12, 24 or 28 bytes.
            let err = decode(&bytes, &DecoderConfig::default()).unwrap_err();
            let size = content["content_size"].as_u64().unwrap();
            assert!(
                matches!(&err.error, IgtlError::Inconsistent { what: "POSITION", detail }
                if detail.contains(&format!("{size} bytes"))),
                "{file}: {err:?}"
            );
            assert_eq!(err.skip, Some(bytes.len()));
            continue;
        }
        versions.insert(header.version);
        let m = decode_one(&bytes);
        assert_eq!(m.message_id as u64, case["message_id"].as_u64().unwrap(), "{file}");
        let metadata: Vec<MetadataEntry> = case["metadata"]
            .as_array()
            .unwrap()
            .iter()
            .map(|e| MetadataEntry {
                key: e[0].as_str().unwrap().into(),
                encoding: e[1].as_u64().unwrap() as u16,
                value: e[2].as_str().unwrap().as_bytes().to_vec(),
            })
            .collect();
        assert_eq!(m.metadata, metadata, "{file}");
        match (&m.content, str_of(content, "kind")) {
            (Content::Transform(t), "TRANSFORM") => assert_eq!(t.matrix.to_vec(), f32s(&content["matrix"])),
            (Content::String(s), "STRING") => {
                assert_eq!(s.encoding as u64, content["encoding"].as_u64().unwrap());
                assert_eq!(s.bytes, str_of(content, "text").as_bytes());
            }
            (Content::Point(points), "POINT") => {
                let expected = content["points"].as_array().unwrap();
                assert_eq!(points.len(), expected.len(), "{file}");
                for (p, e) in points.iter().zip(expected) {
                    assert_eq!(p.name, str_of(e, "name"));
                    assert_eq!(p.group, str_of(e, "group"));
                    assert_eq!(p.owner, str_of(e, "owner"));
                    let rgba: Vec<u8> =
                        e["rgba"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap() as u8).collect();
                    assert_eq!(p.rgba.to_vec(), rgba);
                    assert_eq!(p.position.to_vec(), f32s(&e["position"]));
                    assert_eq!(p.diameter, e["diameter"].as_f64().unwrap() as f32);
                }
            }
            (c, kind) => panic!("{file}: decoded {c:?}, manifest says {kind}"),
        }
        assert_eq!(encode(&m).unwrap(), bytes, "{file}: re-encoding differs");
    }
    assert_eq!(versions.into_iter().collect::<Vec<_>>(), vec![1, 2, 3]);
}

/// With `IGTL_EXPORT_DIR` set, writes every sample in every version there, for
/// `scripts/igtl-fixtures.py --check DIR` to read with pyigtl; otherwise does nothing.
#[test]
fn export_for_pyigtl() {
    let Some(dir) = std::env::var_os("IGTL_EXPORT_DIR") else { return };
    let dir = PathBuf::from(dir);
    std::fs::create_dir_all(&dir).unwrap();
    for version in 1..=3 {
        for (i, content) in samples().into_iter().enumerate() {
            let m = message(version, content);
            let name = format!("v{version}-{i:02}-{}.igtl", m.content.type_name().to_lowercase());
            std::fs::write(dir.join(name), encode(&m).unwrap()).unwrap();
        }
    }
}

// ---- properties ----

fn text(max: usize) -> impl Strategy<Value = String> {
    proptest::collection::vec(proptest::char::range('!', '~'), 0..=max).prop_map(|c| c.into_iter().collect())
}

fn float() -> impl Strategy<Value = f32> {
    -1.0e6f32..1.0e6
}

fn content() -> impl Strategy<Value = Content> {
    let point = (text(64), text(32), any::<[u8; 4]>(), [float(), float(), float()], float(), text(20)).prop_map(
        |(name, group, rgba, position, diameter, owner)| PointElement { name, group, rgba, position, diameter, owner },
    );
    let tdata = (text(20), any::<u8>(), any::<u8>(), proptest::array::uniform12(float()))
        .prop_map(|(name, kind, reserved, matrix)| TDataElement { name, kind, reserved, matrix });
    let orientation = prop_oneof![
        Just(Orientation::None),
        proptest::array::uniform3(float()).prop_map(Orientation::Xyz),
        proptest::array::uniform4(float()).prop_map(Orientation::Full),
    ];
    prop_oneof![
        proptest::array::uniform12(float()).prop_map(|matrix| Content::Transform(Transform { matrix })),
        (proptest::array::uniform3(float()), orientation)
            .prop_map(|(position, orientation)| Content::Position(Position { position, orientation })),
        proptest::collection::vec(point, 0..4).prop_map(Content::Point),
        proptest::collection::vec(tdata, 0..4).prop_map(Content::TData),
        (any::<u16>(), any::<i64>(), text(20), text(100)).prop_map(|(code, subcode, error_name, message)| {
            Content::Status(Status { code, subcode, error_name, message })
        }),
        (any::<u16>(), proptest::collection::vec(any::<u8>(), 0..200))
            .prop_map(|(encoding, bytes)| Content::String(StringContent { encoding, bytes })),
    ]
}

fn any_message() -> impl Strategy<Value = Message> {
    let entry = (".{0,12}", any::<u16>(), proptest::collection::vec(any::<u8>(), 0..24))
        .prop_map(|(key, encoding, value)| MetadataEntry { key, encoding, value });
    (1u16..=3, text(20), any::<u32>(), any::<u32>(), any::<u32>(), proptest::collection::vec(entry, 0..5), content())
        .prop_map(|(version, device_name, seconds, fraction, id, metadata, content)| {
            let v1 = version == 1;
            Message {
                version,
                device_name,
                timestamp: Timestamp { seconds, fraction },
                message_id: if v1 { 0 } else { id },
                metadata: if v1 { Vec::new() } else { metadata },
                content,
            }
        })
}

proptest! {
    #[test]
    fn encode_then_decode_is_the_identity(m in any_message()) {
        let bytes = encode(&m).unwrap();
        prop_assert_eq!(decode_one(&bytes), m);
    }

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let _ = decode(&bytes, &DecoderConfig::default());
        let mut fixed = bytes;
        fix_crc(&mut fixed);
        let _ = decode(&fixed, &DecoderConfig { max_body: u64::MAX });
    }

    #[test]
    fn mutated_messages_never_panic(
        m in any_message(),
        edits in proptest::collection::vec((any::<proptest::sample::Index>(), any::<u8>()), 1..6),
        cut in any::<proptest::sample::Index>(),
        fix in any::<bool>(),
    ) {
        let mut bytes = encode(&m).unwrap();
        for (at, value) in edits {
            let i = at.index(bytes.len());
            bytes[i] = value;
        }
        if fix {
            fix_crc(&mut bytes);
        }
        let _ = decode(&bytes, &DecoderConfig::default());
        let _ = decode(&bytes[..cut.index(bytes.len() + 1)], &DecoderConfig::default());
        if let Ok(Decoded::Message { message, consumed }) = decode(&bytes, &DecoderConfig::default()) {
            // Whatever decodes must encode again, to a message no longer than what came.
            prop_assert!(consumed <= bytes.len());
            let _ = encode(&message);
        }
    }
}
