//! End to end through the CLI, as CI can run it without any external data: `focusreg synth`
//! makes bin scenes of a procedural part, `focusreg bench` registers them with the geometric
//! pipeline and with the default (`auto`: the cascade of learned focusing and point-pair
//! voting) and scores the predictions against the simulator's ground truth.
//!
//! The floors are well below what the pipeline reaches on these seeds (MF ~0.97), so they
//! catch regressions, not noise.

use std::path::Path;

mod common;
use common::focusreg_ok;

/// Synthesises three scenes of `part`, benches them with `--method method`, returns the
/// summary JSON.
fn synth_and_bench(dir: &Path, part: &str, seed: u64, method: &str) -> serde_json::Value {
    let set = dir.join(part);
    let pred = dir.join(format!("{part}-{method}-pred"));
    let summary = dir.join(format!("{part}-{method}.json"));
    let s = |p: &Path| p.to_str().unwrap().to_string();
    focusreg_ok(&[
        "synth",
        "--mesh",
        &format!("builtin:{part}"),
        "--scenes",
        "3",
        "--n-min",
        "6",
        "--n-max",
        "12",
        "--seed",
        &seed.to_string(),
        "--out",
        &s(&set),
    ]);
    let summary_s = s(&summary);
    focusreg_ok(&[
        "bench",
        "--set",
        &s(&set),
        "--pred-out",
        &s(&pred),
        "--json",
        &summary_s,
        "--method",
        method,
    ]);
    // Every scene got a prediction file in the documented format.
    for e in std::fs::read_dir(set.join("scenes")).unwrap() {
        let name = e.unwrap().file_name().into_string().unwrap();
        let p: serde_json::Value =
            serde_json::from_slice(&std::fs::read(pred.join(format!("{name}.json"))).unwrap()).unwrap();
        for inst in p["instances"].as_array().unwrap() {
            assert_eq!(inst["pose"].as_array().unwrap().len(), 16);
            let c = inst["confidence"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&c));
            assert_eq!(inst["center"].as_array().unwrap().len(), 3);
            assert!(inst["inlier_ratio"].as_f64().is_some());
        }
        for stage in ["preprocess", "focus", "match", "refine", "total"] {
            assert!(p["timing_ms"][stage].as_f64().is_some(), "timing_ms.{stage} missing");
        }
    }
    serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap()
}

/// MR / MP / MF of a bench summary, with the floors every method must reach here.
fn scores(summary: &serde_json::Value, what: &str) -> (f64, f64, f64) {
    let e = &summary["eval"];
    let (mr, mp, mf) = (e["MR"].as_f64().unwrap(), e["MP"].as_f64().unwrap(), e["MF"].as_f64().unwrap());
    eprintln!("{what}: MR {mr:.3} MP {mp:.3} MF {mf:.3}");
    assert!(mf >= 0.85, "{what}: MF {mf:.3} below the floor (MR {mr:.3}, MP {mp:.3})");
    assert!(mp >= 0.85, "{what}: MP {mp:.3} below the floor");
    (mr, mp, mf)
}

#[test]
fn geometric_pipeline_finds_the_parts_in_synthetic_bins() {
    let tmp = tempfile::tempdir().unwrap();
    for (part, seed) in [("nut", 7), ("tee", 7), ("screw", 11)] {
        let summary = synth_and_bench(tmp.path(), part, seed, "geometric");
        assert_eq!(summary["stages"]["focus"], "Geometric");
        scores(&summary, part);
        let center_recall = summary["centers"]["MR"].as_f64().unwrap();
        assert!(center_recall >= 0.8, "{part}: focusing center recall {center_recall:.3}");
        // The looser hit radii, then the reference code's criterion, each with its figures.
        let sweep = summary["centers_sweep"].as_array().unwrap();
        let hits: Vec<&str> = sweep.iter().map(|s| s["hit"].as_str().unwrap()).collect();
        assert_eq!(hits, ["0.25 x radius", "0.5 x radius", "1 x radius", "reference code"]);
        for s in sweep {
            let (r, p) = (s["MR"].as_f64().unwrap(), s["MP"].as_f64().unwrap());
            assert!((0.0..=1.0).contains(&r) && (0.0..=1.0).contains(&p), "{part}: {s}");
        }
        // The reference criterion is looser than one radius for parts of this size.
        assert!(sweep[3]["MR"].as_f64().unwrap() >= center_recall, "{part}: {sweep:?}");
    }
}

/// The default method (the cascade with the shipped focusing network) on parts the network
/// never saw, at the same floors.
#[test]
fn the_default_cascade_finds_the_parts_in_synthetic_bins() {
    let tmp = tempfile::tempdir().unwrap();
    for (part, seed) in [("nut", 7), ("tee", 7), ("screw", 11)] {
        let summary = synth_and_bench(tmp.path(), part, seed, "auto");
        // The shipped network loaded: auto did not fall back to voting alone.
        assert_eq!(summary["stages"]["focus"], "Cascade", "{}", summary["stages"]);
        scores(&summary, &format!("{part} (auto)"));
    }
}
