//! Command-line subcommands other than `serve`.

pub mod backup;
pub mod pivot;
pub mod reproduce;
pub mod spin;
pub mod token;
