//! Services: what the server does, between the mathematics of
//! `trackerr-core` and the edges (`http`, `cli`, the job runtime). They
//! know the [`Store`](crate::store::Store) traits, never axum or the
//! database library (docs/design.md, "Layers").
//!
//! * [`models`]: the builtin models and the resolution of model references;
//! * [`sessions`]: session statistics and the records a backend stores;
//! * [`tokens`]: making API tokens.

pub mod models;
pub mod sessions;
pub mod tokens;
