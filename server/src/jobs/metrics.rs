//! `trackerr_job_duration_seconds{kind}`: the histogram of finished runs
//! (succeeded or failed) of this process, rendered by `GET /metrics`.

use crate::metrics::Histogram;
use std::collections::BTreeMap;
use std::sync::Mutex;

/// Upper bounds of the job duration buckets, seconds.
const JOB_BUCKETS: [f64; 12] = [0.01, 0.05, 0.1, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 300.0, 1800.0];

static JOB_SECONDS: Mutex<BTreeMap<String, Histogram>> = Mutex::new(BTreeMap::new());

/// Records a finished job run of `kind` that took `seconds`.
pub fn observe(kind: &str, seconds: f64) {
    let mut r = JOB_SECONDS.lock().unwrap_or_else(|e| e.into_inner());
    r.entry(kind.to_string()).or_default().observe(&JOB_BUCKETS, seconds);
}

/// Appends the job duration histogram in Prometheus text format.
pub fn render(out: &mut String) {
    out.push_str(
        "# HELP trackerr_job_duration_seconds Duration of finished job runs.\n\
         # TYPE trackerr_job_duration_seconds histogram\n",
    );
    let r = JOB_SECONDS.lock().unwrap_or_else(|e| e.into_inner());
    for (kind, h) in r.iter() {
        let labels = format!("kind=\"{}\"", crate::metrics::escape(kind));
        h.render(out, "trackerr_job_duration_seconds", &labels, &JOB_BUCKETS);
    }
}
