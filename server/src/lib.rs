//! trackerr-server: configuration, HTTP routes, storage, job queue and
//! importers around the pure mathematics of trackerr-core.

pub mod app;
pub mod cli;
pub mod config;
pub mod http;
pub mod igtl;
pub mod igtl_service;
pub mod import;
pub mod jobs;
pub mod metrics;
pub mod services;
pub mod store;
