//! Fuzzes `trackerr_server::import::rom::parse`: it must never panic, and a
//! file it accepts must make a valid tool.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(rom) = trackerr_server::import::rom::parse(data) {
        let spec = trackerr_server::services::tools::spec_from_rom("fuzz", &rom);
        assert!(spec.validate().is_empty(), "an accepted .rom file makes an invalid tool: {spec:?}");
    }
});
