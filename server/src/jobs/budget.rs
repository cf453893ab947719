//! Compute budgets (docs/reliability.md, "Job queue bounds"): before a job is
//! queued, its kind estimates the computation its params ask for — the work
//! units it will do (repeats × models × poses registered, frames × markers
//! synthesized, …) times the measured cost of one unit — and `POST /jobs`
//! refuses (422, naming the params that drive the cost) an estimate above
//! `Config::max_job_seconds`.
//!
//! The costs are **single-core** seconds per unit of the core computation,
//! measured with the `measure_unit_costs` test of this module, which prints
//! the figures to put here:
//!
//! ```text
//! cargo test -p trackerr-server --lib budget::tests::measure_unit_costs -- --ignored --nocapture
//! ```
//!
//! (trackerr-core is optimised in test builds too, Cargo.toml). The
//! reference machine is the 2-core x86-64 KVM VM of docs/reliability.md
//! ("Load"), one thread, measured while other builds shared its cores, and
//! rounded up to one significant digit; the figures are in
//! docs/reliability.md, "Job queue bounds". The jobs run on every core, so a
//! job usually finishes well within its estimate; the wall-clock limit
//! (`Config::job_time_limit`) catches the rest.
//!
//! `pivot_calibration`, `reference_body` and `fit_error_model` work on one
//! stored session, whose size the upload limit bounds; they have no estimate
//! and only the wall-clock limit applies, except the Monte-Carlo that
//! `pivot_calibration`'s `predict_samples` asks for.

use super::kinds::simulate_calibration::PoseSource;
use crate::services::Error;
use trackerr_api::job::EstimationMethod;
use trackerr_api::problem::FieldError;
use trackerr_core::sim::reproduce::Sizes;

/// Seconds per simulated calibration pose: one registration of the pointer's
/// markers and its share of the pivot solve (`simulate_calibration`, per
/// repeat × model × `n_poses`).
pub const CALIBRATION_POSE_SECONDS: f64 = 2.0e-6;
/// Seconds per laparoscope registration: one collar, model and pose at one
/// obscuration level (`simulate_laparoscope`, per poses × collars × models ×
/// levels, plus one level for a distance sweep).
pub const LAPAROSCOPE_REGISTRATION_SECONDS: f64 = 1.0e-6;
/// Seconds per distance of a laparoscope distance sweep (per poses × collars
/// × models × distances).
pub const LAPAROSCOPE_DISTANCE_SECONDS: f64 = 4.0e-8;
/// Seconds per simulated visibility frame (`simulate_visibility`, per
/// repeats × models × session frames).
pub const VISIBILITY_FRAME_SECONDS: f64 = 2.0e-5;
/// Seconds of one `validate_estimation` run with `method: paper` (fixed
/// sizes: the default sweeps of `trackerr_core::sim::validation::ValidationOptions`).
pub const ESTIMATION_SECONDS: f64 = 1.0;
/// Seconds of one `validate_estimation` run with `method: joint`.
pub const JOINT_ESTIMATION_SECONDS: f64 = 10.0;
/// Seconds per synthesized marker sample (`synthesize_session`, per frames ×
/// markers).
pub const SYNTHESIS_SAMPLE_SECONDS: f64 = 5.0e-7;

/// The estimated computation of one job.
#[derive(Debug, Clone, PartialEq)]
pub struct Estimate {
    /// Single-core seconds.
    pub seconds: f64,
    /// The work counted, in words, e.g. `repeats × models × n_poses = 1000 × 1 × 100 calibration poses`.
    pub work: String,
    /// The params that drive the cost (named as in the request, e.g. `repeats`).
    pub fields: Vec<&'static str>,
}

impl Estimate {
    fn new(seconds: f64, work: String, fields: &[&'static str]) -> Self {
        Self { seconds, work, fields: fields.to_vec() }
    }
}

/// 422 naming every field of `estimate` when it is above `max_seconds`.
pub fn check(estimate: &Estimate, max_seconds: u64) -> Result<(), Error> {
    if estimate.seconds <= max_seconds as f64 {
        return Ok(());
    }
    let message = format!(
        "the job is estimated at {:.0} s of computation ({}), more than this server's limit of {max_seconds} s \
         (--max-job-seconds); lower this parameter or split the job",
        estimate.seconds.ceil(),
        estimate.work
    );
    Err(Error::Validation(estimate.fields.iter().map(|f| FieldError::new(*f, message.clone())).collect()))
}

/// `validate_estimation`: one run at the fixed sizes of its `method`.
pub fn estimation(method: EstimationMethod) -> Estimate {
    let seconds = match method {
        EstimationMethod::Paper => ESTIMATION_SECONDS,
        EstimationMethod::Joint => JOINT_ESTIMATION_SECONDS,
    };
    Estimate::new(seconds, format!("one {method} estimation validation at fixed sizes"), &["method"])
}

/// `simulate_calibration`: repeats × models × n_poses calibration poses (and
/// the synthetic sweep's frames, made once).
pub fn calibration(repeats: u64, models: u64, n_poses: u64, poses: &PoseSource) -> Estimate {
    let units = repeats as f64 * models as f64 * n_poses as f64;
    let sweep = match poses {
        PoseSource::Synthetic(s) => s.frames as f64,
        PoseSource::Session(_) => 0.0,
    };
    Estimate::new(
        (units + sweep) * CALIBRATION_POSE_SECONDS,
        format!("repeats × models × n_poses = {repeats} × {models} × {n_poses} calibration poses"),
        &["repeats", "n_poses"],
    )
}

/// Seconds per RANSAC iteration and pose: the inlier test of every pose
/// against each model, with its share of the refits (`bench/pivot.sh`: 445 µs
/// for 10 iterations × 1151 poses, about 40 ns, rounded up).
pub const RANSAC_POSE_SECONDS: f64 = 5.0e-8;

/// `pivot_calibration`'s costs beyond one calibration: `iterations × poses`
/// RANSAC inlier tests (method `ransac`) and `predict_samples × poses`
/// Monte-Carlo calibration poses (docs/method.md §3.9), at the cost of a
/// simulated one; `None` when it asks for neither.
pub fn pivot(ransac_iterations: Option<u64>, predict_samples: Option<u64>, poses: u64) -> Option<Estimate> {
    let mut parts = Vec::new();
    let (mut seconds, mut fields) = (0.0, Vec::new());
    if let Some(n) = ransac_iterations {
        seconds += n as f64 * poses as f64 * RANSAC_POSE_SECONDS;
        parts.push(format!("ransac.iterations × poses = {n} × {poses} inlier tests"));
        fields.push("ransac.iterations");
    }
    if let Some(n) = predict_samples {
        seconds += n as f64 * poses as f64 * CALIBRATION_POSE_SECONDS;
        parts.push(format!("predict_samples × poses = {n} × {poses} calibration poses"));
        fields.push("predict_samples");
    }
    (!fields.is_empty()).then(|| Estimate::new(seconds, parts.join(", "), &fields))
}

/// `simulate_laparoscope`: poses × collars × models × (levels + 1 for a
/// sweep) registrations and poses × collars × models × distances projections.
pub fn laparoscope(poses: u64, collars: u64, models: u64, levels: u64, distances: u64) -> Estimate {
    let cells = poses as f64 * collars as f64 * models as f64;
    let registrations = cells * (levels + u64::from(distances > 0)) as f64;
    let seconds =
        registrations * LAPAROSCOPE_REGISTRATION_SECONDS + cells * distances as f64 * LAPAROSCOPE_DISTANCE_SECONDS;
    Estimate::new(
        seconds,
        format!(
            "poses × collars × models = {poses} × {collars} × {models}, at {levels} obscuration levels and {distances} \
             distances"
        ),
        &["poses", "obscured", "distances_mm"],
    )
}

/// `simulate_visibility`: repeats × models × session frames.
pub fn visibility(repeats: u64, models: u64, frames: u64) -> Estimate {
    Estimate::new(
        repeats as f64 * models as f64 * frames as f64 * VISIBILITY_FRAME_SECONDS,
        format!("repeats × models × session frames = {repeats} × {models} × {frames}"),
        &["repeats"],
    )
}

/// `synthesize_session`: frames × markers samples.
pub fn synthesis(frames: u64, markers: u64) -> Estimate {
    Estimate::new(
        frames as f64 * markers as f64 * SYNTHESIS_SAMPLE_SECONDS,
        format!("frames × markers = {frames} × {markers} marker samples"),
        &["motion.frames"],
    )
}

/// `reproduce_paper`: its experiments (docs/reproduction.md, see
/// `trackerr_core::sim::reproduce`) at the sizes of [`Sizes::new`], each
/// with the unit cost of its kind.
pub fn reproduce(quick: bool) -> Estimate {
    let s = Sizes::new(quick);
    // R1, R2: one joint estimation validation; R3, R4: five curves on the composite
    // session; R5: three models; R6, R7: two collars × two models, 7 levels, 31 distances.
    let seconds = JOINT_ESTIMATION_SECONDS
        + visibility(s.visibility_repeats as u64, 5, s.composite_frames as u64).seconds
        + (s.calibration_repeats * 3 * s.calibration_poses + s.pointer_frames) as f64 * CALIBRATION_POSE_SECONDS
        + laparoscope(s.laparoscope_poses as u64, 2, 2, 7, 31).seconds;
    Estimate::new(
        seconds,
        format!("the paper's experiments at {} sizes", if quick { "quick" } else { "full" }),
        &["quick"],
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::jobs::kinds::simulate_calibration::{SyntheticKind, SyntheticPoses};
    use std::time::Instant;
    use trackerr_core::geometry::Vec3;
    use trackerr_core::model::ErrorModel;
    use trackerr_core::sim::{calibration, laparoscope, reproduce, validation, visibility};
    use trackerr_core::synth::{DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, laparoscope_poses, pivot_sweep};

    fn sweep(frames: u64) -> PoseSource {
        PoseSource::Synthetic(SyntheticPoses {
            kind: SyntheticKind::Pivot,
            frames,
            frame_rate_hz: DEFAULT_FRAME_RATE_HZ,
            divot: DEFAULT_DIVOT,
        })
    }

    #[test]
    fn the_default_reproduction_fits_the_default_budget() {
        let full = reproduce(false);
        assert!(full.seconds > reproduce(true).seconds);
        check(&full, crate::config::DEFAULT_MAX_JOB_SECONDS).expect("the full reproduce_paper is accepted");
    }

    #[test]
    fn estimates_grow_with_their_params_and_refusals_name_them() {
        let small = calibration(1000, 1, 100, &sweep(5838));
        let big = calibration(1_000_000, 32, 100_000, &sweep(5838));
        assert!(big.seconds > 1e3 * small.seconds);
        check(&small, 3600).expect("the default calibration is accepted");
        let Error::Validation(errors) = check(&big, 3600).unwrap_err() else { panic!("not a validation error") };
        let fields: Vec<&str> = errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(fields, ["repeats", "n_poses"]);
        assert!(errors[0].message.contains("3600 s"), "{}", errors[0].message);
        assert!(laparoscope(6000, 1, 1, 7, 10).seconds < laparoscope(6000, 2, 1, 7, 10).seconds);
        assert!(visibility(1, 1, 5530).seconds < visibility(1000, 1, 5530).seconds);
        assert!(synthesis(5838, 4).seconds < synthesis(10_000_000, 4).seconds);
    }

    /// Times each kind's core computation on one thread and prints the
    /// seconds per unit to compare with the constants above (see the module
    /// documentation for the command).
    #[test]
    #[ignore = "a measurement, not a check: run it to refresh the unit costs"]
    fn measure_unit_costs() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        pool.install(|| {
            let truth = ErrorModel::paper_table3();
            let pointer = reproduce::canonical_body("standard-pointer").unwrap();
            let composite = reproduce::canonical_body("composite").unwrap();
            let timed = |what: &str, units: f64, constant: f64, f: &mut dyn FnMut()| {
                let t0 = Instant::now();
                f();
                let per_unit = t0.elapsed().as_secs_f64() / units;
                eprintln!("{what}: {per_unit:.3e} s per unit (constant {constant:.3e})");
            };

            let tip = pointer.tip.unwrap();
            let poses = pivot_sweep(&tip, &Vec3::from(DEFAULT_DIVOT), 5838, DEFAULT_FRAME_RATE_HZ, 1).unwrap().poses;
            let models = vec![("truth".to_string(), truth.clone())];
            timed("calibration pose", 200.0 * 100.0, CALIBRATION_POSE_SECONDS, &mut || {
                calibration::simulate_calibration(&pointer, &poses, &models, 100, 200, 1, None).unwrap();
            });

            let collar = reproduce::canonical_body("collar-flat").unwrap();
            let lap = laparoscope_poses(2000, 1);
            timed("laparoscope registration", 2000.0 * 7.0, LAPAROSCOPE_REGISTRATION_SECONDS, &mut || {
                laparoscope::simulate_laparoscope(
                    std::slice::from_ref(&collar),
                    &models,
                    &lap,
                    &[0, 1, 2, 3, 4, 5, 6],
                    None,
                    1,
                    None,
                )
                .unwrap();
            });
            let distances: Vec<f64> = (0..200).map(f64::from).collect();
            let t0 = Instant::now();
            laparoscope::simulate_laparoscope(
                std::slice::from_ref(&collar),
                &models,
                &lap,
                &[],
                Some(&distances),
                1,
                None,
            )
            .unwrap();
            let sweep_only = t0.elapsed().as_secs_f64() - 2000.0 * LAPAROSCOPE_REGISTRATION_SECONDS;
            eprintln!(
                "laparoscope distance: {:.3e} s per unit (constant {LAPAROSCOPE_DISTANCE_SECONDS:.3e})",
                sweep_only.max(0.0) / (2000.0 * 200.0)
            );

            let options = validation::ValidationOptions::default();
            let (_, frames) =
                validation::synthesize_sweep(&composite, &truth, options.composite_frames, &options, 1).unwrap();
            let curves = vec![visibility::VisibilityModel::from_model("truth", &truth)];
            timed("visibility frame", 2.0 * frames.len() as f64, VISIBILITY_FRAME_SECONDS, &mut || {
                let opts = visibility::VisibilityOptions { repeats: 2 };
                visibility::simulate_visibility(&composite, &frames, &curves, None, &opts, 1, None).unwrap();
            });

            timed("estimation validation (paper)", 1.0, ESTIMATION_SECONDS, &mut || {
                validation::validate_estimation(&truth, &pointer, &composite, &options, 1, None).unwrap();
            });
            let joint = validation::ValidationOptions { method: validation::Method::Joint, ..Default::default() };
            timed("estimation validation (joint)", 1.0, JOINT_ESTIMATION_SECONDS, &mut || {
                validation::validate_estimation(&truth, &pointer, &composite, &joint, 1, None).unwrap();
            });

            timed(
                "synthesized marker sample",
                5838.0 * composite.markers.len() as f64,
                SYNTHESIS_SAMPLE_SECONDS,
                &mut || {
                    validation::synthesize_sweep(&composite, &truth, 5838, &options, 2).unwrap();
                },
            );

            let t0 = Instant::now();
            reproduce::reproduce(true, 0, None).unwrap();
            eprintln!(
                "reproduce_paper quick: {:.1} s (estimate {:.1} s)",
                t0.elapsed().as_secs_f64(),
                reproduce(true).seconds
            );
        });
    }
}
