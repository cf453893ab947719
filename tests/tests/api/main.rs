//! The end-to-end tests: one test binary, one module per area of the API,
//! each test a real server (`trackerr_tests::spawn_app`) over real HTTP.
//!
//! One binary links once, where a file per area linked the server fourteen
//! times. A new area is a module here: a new file directly in `tests/tests`
//! would be a test binary of its own. Run one area with a filter, e.g.
//! `cargo test -p trackerr-tests jobs::`.

mod auth;
mod formats;
mod fuzz_findings;
mod hostile_requests;
mod hostile_uploads;
mod igtl;
mod job_limits;
mod jobs;
mod models;
mod pivot_methods;
mod realtime;
mod service;
mod sessions;
mod slow_clients;
mod spin;
mod tools;
mod trackers;
mod undefined_statistics;
