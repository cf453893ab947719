//! Fuzzes `trackerr_server::igtl::decode`, the OpenIGTLink decoder: it must
//! never panic, what it consumes must lie within the input (a skip only
//! goes beyond it for an unknown version, refused from its header), and a message it
//! accepts must encode to bytes that decode and encode again to the same
//! bytes (compared as bytes, since an f32 NaN is not equal to itself).
#![no_main]

use trackerr_server::igtl::{DecoderConfig, Decoded, IgtlError, decode, encode};

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let config = DecoderConfig::default();
    match decode(data, &config) {
        Ok(Decoded::NeedMore(n)) => assert!(n > 0),
        Ok(Decoded::Unknown { consumed, .. }) => assert!(consumed <= data.len()),
        Ok(Decoded::Message { message, consumed }) => {
            assert!(consumed <= data.len());
            if let Ok(bytes) = encode(&message) {
                let Ok(Decoded::Message { message: again, consumed }) = decode(&bytes, &config) else {
                    panic!("our own encoding of {message:?} does not decode");
                };
                assert_eq!(consumed, bytes.len());
                assert_eq!(encode(&again).ok(), Some(bytes), "the encoding does not round-trip");
            }
        }
        Err(e) => assert!(
            e.skip.is_none_or(|s| s <= data.len() || matches!(e.error, IgtlError::UnsupportedVersion(_))),
            "{e:?}"
        ),
    }
});
