//! trackerr-api: the wire types of docs/api.md, shared by the server, the tests and
//! any Rust client.

pub mod doc;
pub mod job;
pub mod model;
pub mod pivot;
pub mod problem;
pub mod session;
pub mod spin;
pub mod tool;
pub mod tracker;
