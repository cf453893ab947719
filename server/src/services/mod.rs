//! Services: what the server does, between the mathematics of
//! `trackerr-core` and the edges (`http`, `cli`, the job runtime). They
//! know the [`Store`](crate::store::Store) traits, never axum or the
//! database library (docs/design.md, "Layers").
//!
//! * [`error`]: the domain error, [`Error`];
//! * [`json`]: JSON values to typed params, naming the field at fault;
//! * [`models`]: the builtin models and the resolution of model references;
//! * [`pivot`]: the calibration error a model predicts for a pivot calibration;
//! * [`sessions`]: session statistics and the records a backend stores;
//! * [`tokens`]: making API tokens;
//! * [`tools`]: stored tools as geometry.

pub mod error;
pub mod json;
pub mod models;
pub mod pivot;
pub mod sessions;
pub mod tokens;
pub mod tools;

pub use error::Error;
