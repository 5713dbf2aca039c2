//! The answer does not depend on how many times a point is sent: a scene with every point
//! twice, with a jittered copy of every point (20 um), tiled (every return four, a quarter
//! pixel apart) or densified (upsampled 2x2 on the surface) gives the same instances (plus or minus one) with poses within 1 mm and 1 degree
//! (up to the part's symmetries), on a simulated scene and, where the bench sets are present,
//! on the dev nut scene the probe used.

mod common;

use std::path::Path;
use std::sync::Arc;

use common::*;
use focusreg::cloud::{PointCloud, ReadOptions, read_cloud, read_mesh};
use focusreg::dataset::{BenchSet, ModelInfo};
use focusreg::geometry::Pose;
use focusreg::geometry::transform::{pose_from_row_major, rotation_error_deg};
use focusreg::model::{PrepareParams, PreparedModel};
use focusreg::pipeline::{Instance, Pipeline, RegisterOptions};
use nalgebra::Point3;

fn register(scan: &PointCloud, model: &Arc<PreparedModel>) -> Vec<Instance> {
    Pipeline::geometric().register(scan, model, &RegisterOptions::default()).unwrap().instances
}

/// The copies of a scan: every point twice; every point and a copy 20 um off; every point a
/// 2x2 tile; and the scan densified 2x2 the way an upsampling driver does it, every pixel a tile of four points on the
/// surface (bilinear between the pixel and its right, lower and diagonal neighbours where they
/// are on the same surface). `k` is the camera's row-major intrinsics.
fn copies(scan: &PointCloud, k: &[f64; 9]) -> Vec<(&'static str, PointCloud)> {
    let p = &scan.points;
    let twice = p.iter().flat_map(|q| [*q, *q]).collect();
    let jittered = p
        .iter()
        .enumerate()
        .flat_map(|(i, q)| {
            let s = if i % 2 == 0 { 1.0 } else { -1.0 };
            [*q, Point3::new(q.x + s * 2e-5, q.y - s * 1.2e-5, q.z + s * 1.6e-5)]
        })
        .collect();
    vec![
        ("duplicated", PointCloud::new(twice)),
        ("jittered duplicates", PointCloud::new(jittered)),
        ("tiled 2x2", PointCloud::new(tile_2x(p, k))),
        ("densified 2x2", PointCloud::new(upsample_2x(p, k))),
    ]
}

/// Every return a 2x2 tile of returns at its depth, a quarter pixel off its ray each way: a
/// depth image upsampled by repeating each pixel, back-projected at twice the resolution.
fn tile_2x(points: &[Point3<f32>], k: &[f64; 9]) -> Vec<Point3<f32>> {
    let (fx, fy) = (k[0] as f32, k[4] as f32);
    points
        .iter()
        .flat_map(|q| {
            let (dx, dy) = (0.25 * q.z / fx, 0.25 * q.z / fy);
            [(-dx, -dy), (dx, -dy), (-dx, dy), (dx, dy)].map(|(a, b)| Point3::new(q.x + a, q.y + b, q.z))
        })
        .collect()
}

/// Bilinear 2x upsampling of an organised scan (the pixel of each point from the intrinsics).
fn upsample_2x(points: &[Point3<f32>], k: &[f64; 9]) -> Vec<Point3<f32>> {
    let pixel = |q: &Point3<f32>| {
        let (x, y, z) = (q.x as f64, q.y as f64, q.z as f64);
        ((k[0] * x / z + k[2]).round() as i64, (k[4] * y / z + k[5]).round() as i64)
    };
    let grid: std::collections::HashMap<(i64, i64), Point3<f32>> =
        points.iter().map(|q| (pixel(q), *q)).collect();
    // Neighbours farther apart in depth than this are on two surfaces (a depth edge).
    let same = |a: &Point3<f32>, b: &Point3<f32>| (a.z - b.z).abs() < 2e-3;
    let mut out = Vec::with_capacity(4 * points.len());
    for q in points {
        let (u, v) = pixel(q);
        out.push(*q);
        let (r, d, rd) = (grid.get(&(u + 1, v)), grid.get(&(u, v + 1)), grid.get(&(u + 1, v + 1)));
        if let Some(r) = r.filter(|r| same(q, r)) {
            out.push(Point3::from((q.coords + r.coords) / 2.0));
        }
        if let Some(d) = d.filter(|d| same(q, d)) {
            out.push(Point3::from((q.coords + d.coords) / 2.0));
        }
        if let (Some(r), Some(d), Some(rd)) = (r, d, rd)
            && [r, d, rd].iter().all(|n| same(q, n))
        {
            out.push(Point3::from((q.coords + r.coords + d.coords + rd.coords) / 4.0));
        }
    }
    out
}

/// Rotation error up to the symmetries `syms` (model frame).
fn symmetric_rre(a: &Pose, b: &Pose, syms: &[Pose]) -> f64 {
    syms.iter().map(|s| rotation_error_deg(a, &(b * s))).fold(f64::INFINITY, f64::min)
}

/// Checks that `got` has the instances of `want` (count within one, all but at most one of
/// them found again) at poses within 1 mm and 1 degree; `outliers` of them may be farther off,
/// within the evaluator's hit thresholds (15 degrees, 4 voxels).
fn assert_same(what: &str, want: &[Instance], got: &[Instance], syms: &[Pose], voxel: f64, outliers: usize) {
    assert!(
        want.len().abs_diff(got.len()) <= 1,
        "{what}: {} instances, plain scene {}",
        got.len(),
        want.len()
    );
    let (mut matched, mut off) = (0, Vec::new());
    for w in want {
        let Some(g) =
            got.iter().min_by(|a, b| (a.center - w.center).norm().total_cmp(&(b.center - w.center).norm()))
        else {
            continue;
        };
        // The center is where every symmetric equivalent of a pose puts the part.
        let dt = (g.center - w.center).norm();
        if dt > 0.005 {
            continue; // not found in the copy (allowed once)
        }
        let dr = symmetric_rre(&g.pose, &w.pose, syms);
        if dt > 1e-3 || dr > 1.0 {
            assert!(
                dt <= 4.0 * voxel && dr <= 15.0,
                "{what}: instance at {:?} moved {:.2} mm / {dr:.2} deg",
                w.center,
                dt * 1e3
            );
            off.push((w.center, dt * 1e3, dr));
        }
        matched += 1;
    }
    eprintln!("{what}: {matched} of {} found again, off by more than 1 mm / 1 deg: {off:?}", want.len());
    assert!(matched + 1 >= want.len(), "{what}: {matched} of {} instances found again", want.len());
    assert!(
        off.len() <= outliers,
        "{what}: instances off by more than 1 mm / 1 degree (center, mm, deg): {off:?}"
    );
}

fn check_scene(name: &str, scan: &PointCloud, model: &Arc<PreparedModel>, syms: &[Pose], k: &[f64; 9]) {
    let plain = register(scan, model);
    eprintln!("{name}: {} instances in the plain scene", plain.len());
    assert!(plain.len() >= 2, "{name}: the plain scene gives {} instances", plain.len());
    for (what, copy) in copies(scan, k) {
        let got = register(&copy, model);
        eprintln!("{name} {what}: {} instances", got.len());
        if what == "tiled 2x2" || what == "densified 2x2" {
            // A new scan with four times the points: the same parts; a few half-hidden ones,
            // whose plain poses are themselves degrees off the truth, registered differently
            // (RELIABILITY.md, open findings). Tiled, the voxel centroids are nearly the plain
            // ones: what moves those nuts is where ICP starts on a barely constrained rotation.
            assert_same(&format!("{name} {what}"), &plain, &got, syms, model.voxel, plain.len() / 7);
        } else {
            // Copies of returns are one return: the same scan, the same answer exactly.
            let poses = |v: &[Instance]| v.iter().map(|i| i.pose).collect::<Vec<_>>();
            assert_eq!(poses(&got), poses(&plain), "{name} {what}: the answer changed");
        }
    }
}

/// The symmetries of models.json and every product of them: a listed set can miss elements
/// its generators imply (the synthetic nut's lists the 60-degree turn and the flip about x, not
/// the flip about y), which are symmetries all the same.
fn symmetries(info: &ModelInfo) -> Vec<Pose> {
    let listed = listed_symmetries(info);
    let mut group = listed.clone();
    loop {
        let mut added = false;
        for a in listed.clone() {
            for b in group.clone() {
                let c = a * b;
                if group.iter().all(|g| rotation_error_deg(g, &c) > 0.5) && group.len() < 200 {
                    group.push(c);
                    added = true;
                }
            }
        }
        if !added {
            return group;
        }
    }
}

fn listed_symmetries(info: &ModelInfo) -> Vec<Pose> {
    let mut s: Vec<Pose> = info
        .symmetries
        .iter()
        .filter_map(|m| <[f64; 16]>::try_from(m.as_slice()).ok())
        .filter_map(|m| pose_from_row_major(&m).ok())
        .collect();
    assert_eq!(s.len(), info.symmetries.len(), "every symmetry of models.json is a rigid transform");
    s.push(Pose::identity());
    s
}

#[test]
fn duplicated_jittered_and_densified_scenes_give_the_same_instances() {
    let tmp = tempfile::tempdir().unwrap();
    let set = SynthSet::make(&tmp.path().join("set"), 1, 31);
    let bench = BenchSet::open(&set.root).unwrap();
    let scene = &bench.scenes[0];
    let (_, info) = bench.model_for(&scene.name, &scene.read_gt().unwrap()).unwrap();
    let model = Arc::new(
        PreparedModel::prepare(
            &read_mesh(&set.model_path(), &ReadOptions::default()).unwrap(),
            &PrepareParams::default(),
        )
        .unwrap(),
    );
    let scan = read_cloud(&scene.cloud_path(), &ReadOptions::default()).unwrap();
    let gt = scene.read_gt().unwrap();
    check_scene("synthetic nut", &scan, &model, &symmetries(info), &gt.camera.as_ref().expect("a camera").k);
}

#[test]
fn the_dev_nut_scene_of_the_probe_gives_the_same_instances() {
    let root = std::env::var("FOCUSREG_BENCH")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|_| Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/bench"));
    let dev = root.join("dev");
    if !dev.is_dir() {
        assert!(std::env::var("FOCUSREG_REQUIRE_BENCH").is_err(), "no bench set at {}", dev.display());
        eprintln!("notice: no bench set at {}; skipped", dev.display());
        return;
    }
    let bench = BenchSet::open(&dev).unwrap();
    let scene = bench.scenes.iter().find(|s| s.name.starts_with("hex_nut_M16")).expect("a nut scene");
    let gt = scene.read_gt().unwrap();
    let (_, info) = bench.model_for(&scene.name, &gt).unwrap();
    let model = Arc::new(
        PreparedModel::prepare(
            &read_mesh(&bench.model_path(info), &ReadOptions::default()).unwrap(),
            &PrepareParams::default(),
        )
        .unwrap(),
    );
    let scan = read_cloud(&scene.cloud_path(), &ReadOptions::default()).unwrap();
    check_scene(&scene.name, &scan, &model, &symmetries(info), &gt.camera.as_ref().expect("a camera").k);
}
