//! Error models on the wire (docs/api.md, "Error models"), model references of job
//! parameters and of `/predict`, and the bodies of the real-time services
//! (docs/api.md, "Real-time services"; docs/method.md §3.8 and §6).
//!
//! The model JSON itself is [`trackerr_core::model::ErrorModel`] with its
//! serde shape (`reference/table3-model.json`); the `*Doc` types only
//! describe that shape in the OpenAPI document.
//!
//! One concern per file: `wire.rs` the types and their serde shape,
//! `validation.rs` what is refused and why, `schema.rs` the schema mirror and
//! the hand-written schemas (it says why each cannot be derived).

mod schema;
mod validation;
mod wire;

pub use schema::ErrorModelDoc;
pub use validation::{
    MAX_COVARIANCE_MM2, MAX_DOMAIN_DEG, MAX_LABEL_LEN, MAX_MODEL_DESCRIPTION_LEN, MAX_MODEL_NAME_LEN,
    MAX_SYSTEMATIC_MM, physical_bounds, validate_model,
};
pub use wire::{
    ActivateModel, ActiveModelChanged, CorrectRequest, CorrectResponse, ModelRecord, ModelRef, ModelSource, Pose,
    PredictRequest, PredictResponse, TargetError, ToolRef,
};
