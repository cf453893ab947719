//! Fuzzes `trackerr_server::import::parse(Format::Vicon, ..)`: it must never panic.
#![no_main]

mod common;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    common::run(trackerr_server::import::Format::Vicon, data);
});
