//! Fitting the systematic part on a large session, as the `fit_error_model`
//! job does it (docs/method.md §3.2, §3.5–3.6; docs/joint-estimation.md): a
//! composite pivot sweep of `FRAMES` frames (22 active markers, reference
//! model `paper-table3`, 70° visibility cone, docs/method.md §5), then either
//! the paper's method (reference body refined from the session, leave-one-out
//! samples, linear fit) or the joint fit. Prints one JSON object with each
//! stage's seconds; `bench/fit_large.sh` runs it under `/usr/bin/time -v` for
//! the peak memory (docs/performance.md, "Fitting a large session").
//!
//! `cargo run --release -p trackerr-core --example fit_large -- paper|joint FRAMES`

use std::time::Instant;
use trackerr_core::Vec3;
use trackerr_core::joint::{JointOptions, fit_joint};
use trackerr_core::loo::leave_one_out;
use trackerr_core::model::ErrorModel;
use trackerr_core::reference_body::{ReferenceBodyOptions, refine_reference_body};
use trackerr_core::synth::{
    DEFAULT_DIVOT, DEFAULT_FRAME_RATE_HZ, DEFAULT_VISIBILITY_CONE_DEG, pivot_sweep, synthesize_markers,
};
use trackerr_core::systematic_fit::fit_paper;

#[path = "../tests/common/mod.rs"]
mod common;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let method = args.get(1).map_or("paper", String::as_str).to_string();
    let frames: usize = args.get(2).map_or(100_000, |v| v.parse().expect("FRAMES is a number"));
    let tool = common::body("composite");
    let normals = common::normals(&tool);
    let model = ErrorModel::paper_table3();
    let clock = Instant::now();
    let poses = pivot_sweep(&tool.tip.unwrap(), &Vec3::from(DEFAULT_DIVOT), frames, DEFAULT_FRAME_RATE_HZ, 1).unwrap();
    let session = synthesize_markers(&tool, &poses, &model, Some(DEFAULT_VISIBILITY_CONE_DEG), 1).unwrap();
    let synthesize_s = clock.elapsed().as_secs_f64();
    let clock = Instant::now();
    let stages = match method.as_str() {
        "paper" => {
            let body = refine_reference_body(&tool.positions(), &session, ReferenceBodyOptions::default()).unwrap();
            let refine_s = clock.elapsed().as_secs_f64();
            let samples = leave_one_out(&body.positions, &normals, &session, true).unwrap();
            let loo_s = clock.elapsed().as_secs_f64() - refine_s;
            let fit = fit_paper(&samples).unwrap();
            let fit_s = clock.elapsed().as_secs_f64() - refine_s - loo_s;
            format!(
                "\"refine_body_s\": {refine_s:.4}, \"leave_one_out_s\": {loo_s:.4}, \"fit_s\": {fit_s:.4}, \
                 \"samples\": {}",
                fit.samples
            )
        }
        "joint" => {
            let fit = fit_joint(&tool.positions(), &normals, &session, &JointOptions::default()).unwrap();
            format!(
                "\"samples\": {}, \"iterations\": {}, \"converged\": {}",
                fit.samples, fit.iterations, fit.converged
            )
        }
        other => panic!("method {other:?}: give paper or joint"),
    };
    let total_s = clock.elapsed().as_secs_f64();
    println!(
        "{{\"method\": \"{method}\", \"frames\": {frames}, \"synthesize_s\": {synthesize_s:.4}, \"total_s\": {total_s:.4}, \
         {stages}, \"threads\": {}}}",
        rayon::current_num_threads()
    );
}
