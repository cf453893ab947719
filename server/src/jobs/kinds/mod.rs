//! One module per job kind (docs/api.md, "Jobs"), each implementing
//! [`JobKind`](super::registry::JobKind) and listed once in
//! [`REGISTRY`](super::registry::REGISTRY). Kinds with randomness take
//! `seed` (an unsigned 64-bit integer), default 0. [`common`] holds what
//! every kind needs, [`simulation`] what the simulation kinds share.

pub mod common;
pub mod fit_error_model;
pub mod pivot_calibration;
pub mod reference_body;
pub mod reproduce_paper;
pub mod simulate_calibration;
pub mod simulate_laparoscope;
pub mod simulate_visibility;
pub mod simulation;
pub mod spin_calibration;
pub mod synthesize_session;
pub mod validate_estimation;
