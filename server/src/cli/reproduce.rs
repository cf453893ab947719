//! `trackerr reproduce [--quick] [--json] [--seed N]` (docs/api.md, "Command
//! line"): runs the paper's experiments R1–R7 in-process
//! ([`trackerr_core::sim::reproduce`], docs/method.md §7) and prints the claim
//! table, or with `--json` the `reproduce_paper` job result.
//!
//! A claim that does not hold is a result, not a failure: it is printed as
//! `NO` and the command still succeeds. Only a run that cannot be computed
//! is an error (exit non-zero).

use std::fmt::Write as _;
use std::time::Instant;
use trackerr_core::sim::reproduce::{Reproduction, reproduce};

/// Runs the reproduction and returns what to print: the claim table (id,
/// claim, paper, measured, holds), or with `json` the pretty JSON of the
/// `reproduce_paper` job result (docs/api.md). `Err` only when the run itself
/// fails (docs/method.md §7: a claim that does not hold is reported, not an error).
pub fn run(quick: bool, json: bool, seed: u64) -> Result<String, String> {
    let started = Instant::now();
    let result = reproduce(quick, seed, None).map_err(|e| format!("the reproduction could not run: {e}"))?;
    if json {
        return serde_json::to_string_pretty(&result).map_err(|e| format!("cannot encode the result: {e}"));
    }
    Ok(table(&result, started.elapsed().as_secs_f64()))
}

/// Wraps `text` to lines of at most `width` characters (on spaces).
fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut line = String::new();
    for word in text.split_whitespace() {
        if !line.is_empty() && line.chars().count() + 1 + word.chars().count() > width {
            lines.push(std::mem::take(&mut line));
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    if !line.is_empty() {
        lines.push(line);
    }
    lines
}

/// The human-readable claim table.
fn table(r: &Reproduction, seconds: f64) -> String {
    let mut out = String::new();
    let kind = if r.quick { "quick" } else { "full" };
    let _ = writeln!(out, "trackerr reproduce: {kind} run, seed {} (docs/method.md §7, claims R1–R7)\n", r.seed);
    let _ = writeln!(out, "{:<4}  {:<5}  claim / paper / measured", "id", "holds");
    let _ = writeln!(out, "{}", "-".repeat(100));
    for c in &r.claims {
        let holds = if c.holds { "yes" } else { "NO" };
        let indent = " ".repeat(13);
        for (label, text) in [("claim:    ", &c.claim), ("paper:    ", &c.paper), ("measured: ", &c.measured)] {
            for (k, line) in wrap(text, 86).into_iter().enumerate() {
                let head = if label == "claim:    " && k == 0 {
                    format!("{:<4}  {:<5}  ", c.id, holds)
                } else {
                    indent.clone()
                };
                let tag = if k == 0 { label } else { "          " };
                let _ = writeln!(out, "{head}{tag}{line}");
            }
        }
        let _ = writeln!(out);
    }
    let held = r.claims.iter().filter(|c| c.holds).count();
    let _ = writeln!(out, "{held} of {} claims hold.", r.claims.len());
    let failing: Vec<&str> = r.claims.iter().filter(|c| !c.holds).map(|c| c.id.as_str()).collect();
    if !failing.is_empty() {
        let _ = writeln!(out, "DOES NOT HOLD: {} (see \"measured\" above for the numbers).", failing.join(", "));
    }
    if r.quick {
        let _ = writeln!(out, "{}", r.sizes.quick_changes);
    }
    let _ = writeln!(out, "Computed in {seconds:.1} s.");
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wraps_on_spaces() {
        assert_eq!(wrap("a bb ccc dddd", 6), vec!["a bb", "ccc", "dddd"]);
        assert!(wrap("", 10).is_empty());
    }
}
