//! trackerr-api: the wire types of API.md, shared by the server, the tests and
//! any Rust client.

pub mod pivot;
pub mod problem;
pub mod tool;
pub mod tracker;
