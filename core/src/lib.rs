//! trackerr-core: the mathematics of Thompson, Penney, Dasgupta and Hawkes,
//! *Improved modelling of tool tracking errors by modelling dependent marker
//! errors*, as fixed by docs/method.md. Pure: no I/O, no async; every random
//! result is reproducible from its seed.

pub mod angles;
pub mod batch;
pub mod batch_angles;
pub mod calibration_error;
pub mod correction;
pub mod correlation;
pub mod first_order;
pub mod frames;
pub mod geometry;
pub mod joint;
mod lanes;
pub mod loo;
pub mod model;
pub mod pivot;
pub mod prediction;
pub mod random_fle;
pub mod reference_body;
pub mod registration;
pub mod session_stats;
pub mod sim;
pub mod spin;
pub mod synth;
pub mod systematic_fit;
pub mod tool;

pub use geometry::{Mat3, Rigid, Vec3};
