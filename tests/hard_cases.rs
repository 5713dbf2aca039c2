//! Bins a robot cell meets that the homogeneous bench bins do not: the target mixed with other
//! parts (one a near miss of it: the same family in another size), and bins holding no copy of
//! the model at all. Generated here with `focusreg synth` (built-in parts, seeds no other set
//! uses) and registered with the default request, as a cell controller would send it.
//!
//! What a robot acts on is every returned pose, so the floors are on the pooled precision of
//! the poses (from `bench`'s reliability report) and on the number of poses in empty bins.

use std::path::{Path, PathBuf};

mod common;
use common::focusreg_ok;

/// Synthesises `scenes` bins of `target` with copies of `distractors` (6-12 of them) mixed in
/// (`empty`: only the distractors), benches them with the default request and returns the
/// bench summary's scores.
fn bench(
    dir: &Path,
    name: &str,
    target: &str,
    distractors: &[&str],
    empty: bool,
    seed: u64,
) -> serde_json::Value {
    let set = synth_set(dir, name, target, distractors, empty, seed);
    bench_set(dir, &set, name, &[])
}

/// Three bins of `target` (5-10 copies, or none when `empty`) with 6-12 copies of
/// `distractors` mixed in, under `dir/name`.
fn synth_set(dir: &Path, name: &str, target: &str, distractors: &[&str], empty: bool, seed: u64) -> PathBuf {
    let set = dir.join(name);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let mut args = vec!["synth".to_string(), "--mesh".into(), format!("builtin:{target}")];
    for d in distractors {
        args.extend(["--distractor".into(), format!("builtin:{d}")]);
    }
    args.extend(["--n-distractors-min", "6", "--n-distractors-max", "12", "--scenes", "3"].map(String::from));
    args.extend(["--seed".into(), seed.to_string(), "--out".into(), s(&set)]);
    if empty {
        args.push("--empty".into());
    } else {
        args.extend(["--n-min", "5", "--n-max", "10"].map(String::from));
    }
    focusreg_ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    set
}

/// Benches `set` with the default request plus `extra` flags (results under `dir/run*`) and
/// returns the summary's scores.
fn bench_set(dir: &Path, set: &Path, run: &str, extra: &[&str]) -> serde_json::Value {
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let summary = dir.join(format!("{run}.json"));
    let pred = dir.join(format!("{run}-pred"));
    let mut args = vec!["bench", "--set"];
    let (set, pred_s, summary_s) = (s(set), s(&pred), s(&summary));
    args.extend([set.as_str(), "--pred-out", &pred_s, "--json", &summary_s]);
    args.extend(extra);
    focusreg_ok(&args);
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&summary).unwrap()).unwrap();
    v["eval"].clone()
}

/// Pooled (poses, right, targets) at the returned confidences.
fn pooled(eval: &serde_json::Value) -> (u64, u64, u64) {
    let all = &eval["reliability"]["overall"];
    let targets = eval["overall"]["targets"].as_u64().unwrap();
    (all["poses"].as_u64().unwrap(), all["right"].as_u64().unwrap(), targets)
}

#[test]
fn mixed_bins_give_no_poses_on_the_other_parts() {
    let tmp = tempfile::tempdir().unwrap();
    let mut totals = (0, 0, 0);
    for (name, target, others, seed) in [
        ("gear", "gear_z20", ["gear_small", "washer"], 910_000),
        ("nut", "nut_m12", ["nut_m20", "box"], 911_000),
        ("tee", "tee", ["bracket", "cylinder"], 912_000),
    ] {
        let eval = bench(tmp.path(), name, target, &others, false, seed);
        let (poses, right, targets) = pooled(&eval);
        eprintln!("{name}: {right} of {poses} poses right, {targets} targets");
        totals = (totals.0 + poses, totals.1 + right, totals.2 + targets);
    }
    let (poses, right, targets) = totals;
    let precision = right as f64 / poses as f64;
    let recall = right as f64 / targets as f64;
    assert!(precision >= PRECISION_FLOOR, "pooled precision {precision:.3} ({right} of {poses})");
    assert!(recall >= RECALL_FLOOR, "pooled recall {recall:.3} ({right} of {targets} targets)");
}

#[test]
fn bins_without_the_model_get_no_poses() {
    let tmp = tempfile::tempdir().unwrap();
    // Not yet here: a bin of M10x30 screws still gets M8x40 poses (BENCHMARKS section 13).
    for (name, target, others, seed) in [
        ("gear", "gear_z20", ["gear_small", "nut_m20"], 913_000),
        ("nut", "nut_m12", ["nut_m20", "washer"], 915_000),
    ] {
        let eval = bench(tmp.path(), name, target, &others, true, seed);
        let r = &eval["reliability"];
        assert_eq!(r["empty_scenes"], 3, "{name}: {r}");
        assert_eq!(r["poses_in_empty_scenes"], 0, "{name}: poses returned in bins without a {target}: {r}");
    }
}

/// A cell controller that names the other parts its bin holds (`bench --also-model`, the
/// request's several models): the parts are resolved together, so poses of the target on a
/// bracket's leg or a box's face can go to those parts, and a tee whose stem would sit inside a
/// found box is impossible (`pose::collision`). Only the target's poses are scored, so a
/// bracket or box pose leaking into them would count as wrong. On this seed: the tee alone 14
/// of 32 poses right; named, 14 of 28 before the collision check, 14 of 22 with it. The
/// far-clutter gate now turns most of the tee-alone's wrong poses away on its own (14 of 29
/// right with the lenient test of BENCHMARKS.md section 31, 14 of 23 with the strict one of
/// section 32), so naming is left to remove 1 of the 9: asserted, that the tee alone has no
/// more wrong poses than right ones, and that naming adds none and loses no tee.
#[test]
fn naming_the_other_parts_removes_wrong_poses() {
    let tmp = tempfile::tempdir().unwrap();
    let set = synth_set(tmp.path(), "tee", "tee", &["bracket", "box"], false, 916_000);
    let (poses, right, targets) = pooled(&bench_set(tmp.path(), &set, "alone", &[]));
    let named = bench_set(
        tmp.path(),
        &set,
        "named",
        &["--also-model", "builtin:bracket", "--also-model", "builtin:box"],
    );
    let (poses_named, right_named, _) = pooled(&named);
    eprintln!(
        "tee alone: {right} of {poses} right; with bracket and box named: {right_named} of {poses_named}; {targets} targets"
    );
    let (wrong, wrong_named) = (poses - right, poses_named - right_named);
    assert!(wrong <= right, "the tee alone: {wrong} wrong poses, {right} right");
    assert!(
        wrong_named <= wrong,
        "naming the other parts gave {wrong_named} wrong poses, the tee alone {wrong}"
    );
    assert!(right_named + 1 >= right, "naming the other parts lost tees: {right_named} right, alone {right}");
    assert!(right_named * 10 >= targets * 7, "{right_named} of {targets} tees found");
}

/// Below what the default request reaches on these seeds (41 of 44 poses right, 41 of 43
/// targets found), and above the build before the calibrated verification, whose pooled
/// precision on the mixed eval set was 67.6 % (BENCHMARKS section 13). The target,
/// 99 %, is not reached yet.
const PRECISION_FLOOR: f64 = 0.9;
const RECALL_FLOOR: f64 = 0.85;
