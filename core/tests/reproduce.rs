//! The quick reproduction of docs/method.md §7 (claims R1–R7, `trackerr
//! reproduce --quick`): every claim is computed from a real run (no
//! placeholder), the result is deterministic (same bytes twice for one
//! seed), and the claims that hold at quick size are asserted.
//!
//! Run: `cargo test -p trackerr-core --release --test reproduce -- --nocapture`.

use std::time::Instant;
use trackerr_core::sim::reproduce::{Reproduction, reproduce};

const SEED: u64 = 1;

fn print(r: &Reproduction) {
    eprintln!("{:<4} {:<6} claim / measured", "id", "holds");
    for c in &r.claims {
        eprintln!(
            "{:<4} {:<6} {}\n            paper:    {}\n            measured: {}",
            c.id, c.holds, c.claim, c.paper, c.measured
        );
    }
}

fn find_nulls(v: &serde_json::Value, path: &str, out: &mut Vec<String>) {
    match v {
        serde_json::Value::Null => out.push(path.to_string()),
        serde_json::Value::Array(a) => {
            a.iter().enumerate().for_each(|(i, x)| find_nulls(x, &format!("{path}[{i}]"), out))
        }
        serde_json::Value::Object(o) => o.iter().for_each(|(k, x)| find_nulls(x, &format!("{path}.{k}"), out)),
        _ => {}
    }
}

#[test]
fn quick_reproduction_computes_every_claim_deterministically() {
    let started = Instant::now();
    let a = reproduce(true, SEED, None).expect("the quick reproduction runs");
    let elapsed = started.elapsed();
    print(&a);
    eprintln!("quick reproduction (seed {SEED}) in {elapsed:.2?}; {}", a.sizes.quick_changes);

    // Every claim computed, in order, with numbers and figures.
    let ids: Vec<&str> = a.claims.iter().map(|c| c.id.as_str()).collect();
    assert_eq!(ids, ["R1", "R2", "R3", "R4", "R5", "R6", "R7"]);
    for c in &a.claims {
        // Computed numbers, not only text: every claim's figures hold finite numbers.
        assert!(
            c.figures.is_object() && has_finite_number(&c.figures),
            "{}: no computed figure in {}",
            c.id,
            c.figures
        );
        assert!(!c.claim.is_empty() && !c.paper.is_empty());
    }
    let json = serde_json::to_string(&a).unwrap();
    // No NaN anywhere (serde_json writes a NaN as null; the only optional figure is the R7 crossing).
    let mut nulls = Vec::new();
    find_nulls(&serde_json::to_value(&a).unwrap(), "", &mut nulls);
    nulls.retain(|p| !p.ends_with("first_distance_flat_below_mm"));
    assert!(nulls.is_empty(), "null (NaN?) figures: {nulls:?}");

    // Deterministic: the same bytes twice.
    let b = reproduce(true, SEED, None).unwrap();
    assert_eq!(json, serde_json::to_string(&b).unwrap(), "the quick reproduction is not deterministic");

    // The claims that hold at quick size.
    let failing: Vec<String> =
        a.claims.iter().filter(|c| !c.holds).map(|c| format!("{}: {}", c.id, c.measured)).collect();
    assert!(failing.is_empty(), "claims that do not hold at quick size: {failing:#?}");
}

/// Whether `v` holds a finite number anywhere inside it.
fn has_finite_number(v: &serde_json::Value) -> bool {
    match v {
        serde_json::Value::Number(n) => n.as_f64().is_some_and(f64::is_finite),
        serde_json::Value::Array(a) => a.iter().any(has_finite_number),
        serde_json::Value::Object(o) => o.values().any(has_finite_number),
        _ => false,
    }
}

/// Every claim holds on several seeds at quick size, the same test CI runs
/// (docs/reproduction.md, "Margins over seeds": every claim held on seeds
/// 0–19 in quick and full runs). Of those, quick seeds 7 and 10 came closest
/// to R5's correlation limit and seed 10 to R3's ratio, and seed 6 to R2's
/// refined-body X bound.
#[test]
fn quick_reproduction_holds_on_several_seeds() {
    for seed in [0, 6, 7, 10] {
        let r = reproduce(true, seed, None).expect("the quick reproduction runs");
        let failing: Vec<String> =
            r.claims.iter().filter(|c| !c.holds).map(|c| format!("{}: {}", c.id, c.measured)).collect();
        assert!(failing.is_empty(), "seed {seed}: claims that do not hold: {failing:#?}");
    }
}
