//! `focusreg bench-kernels`: times the geometry kernels on synthetic scan-like clouds.
//!
//! The cloud is a depth-image-like wavy surface 0.5 m in front of the camera with about 1 mm
//! spacing at 100k points, so neighbour counts per query resemble a real 640x480 scan.

use std::time::Instant;

use clap::Args as ClapArgs;
use focusreg::geometry::ball_query::ball_query;
use focusreg::geometry::dbscan::dbscan;
use focusreg::geometry::grid_index::GridIndex;
use focusreg::geometry::icp::{IcpParams, IcpTarget, icp_point_to_plane};
use focusreg::geometry::normals::{NormalParams, estimate_normals, estimate_normals_within};
use focusreg::geometry::procrustes::weighted_procrustes;
use focusreg::geometry::transform::{random_rotation, transform_points};
use focusreg::geometry::voxel::voxel_grid_indexed;
use focusreg::geometry::{KdIndex, Pose};
use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[derive(ClapArgs, Debug)]
pub struct Args {
    /// Cloud sizes to time, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "100000,1000000")]
    points: Vec<usize>,
    /// Timed repetitions per kernel (the median is printed).
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Worker threads for the parallel kernels (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Also time the focusing network (one ORT thread) on a scene of this many level-0 points,
    /// if the network in `--models-dir` loads.
    #[arg(long, default_value_t = 4096)]
    focus_points: usize,
    #[arg(long, env = "FOCUSREG_MODELS_DIR", default_value = "models")]
    models_dir: std::path::PathBuf,
}

/// Times the learned focusing stage on the scan-like surface scaled so that its first grid
/// level holds about `n` points: input building (Rust) and the scene graph (ONNX Runtime).
fn time_focus_network(args: &Args) {
    use focusreg::learned::inputs::build;
    let net = match focusreg::learned::FocusNetwork::load(&args.models_dir.join("focus"), 1, 1) {
        Ok(n) => n,
        Err(e) => return println!("focusing network: not timed ({e})"),
    };
    let cfg = &net.config;
    // In diameters: a surface with level-0 spacing, n points.
    let side = (args.focus_points as f32).sqrt();
    let pts: Vec<Point3<f32>> = (0..args.focus_points)
        .map(|i| {
            let (x, y) = ((i as f32 % side) * cfg.voxel_l0, (i as f32 / side).floor() * cfg.voxel_l0);
            Point3::new(x, y, 0.3 * (2.0 * x).sin() * (1.5 * y).cos())
        })
        .collect();
    let model_pts: Vec<Point3<f32>> =
        pts.iter().step_by(4).map(|p| Point3::new(p.x * 0.25, p.y * 0.25, p.z)).collect();
    let Some(model_in) = build(&model_pts, cfg, false) else { return };
    let Ok(features) = net.model_features(&model_in) else { return };
    let mut inputs = None;
    let prep = median_ms(args.repeats.max(5), || inputs = build(&pts, cfg, true));
    let Some(inputs) = inputs else { return };
    let _ = net.scene_outputs(&inputs, &features); // the first run allocates
    let infer = median_ms(args.repeats.max(5), || {
        std::hint::black_box(net.scene_outputs(&inputs, &features).ok());
    });
    let n0 = inputs.levels[0].len();
    println!("{:<34} {n0:>10} {prep:>12.1}", "focus net inputs (pyramid, graphs)");
    println!("{:<34} {n0:>10} {infer:>12.1}", "focus net scene branch (ORT, 1 thr)");
}

/// A scan-like surface: a height field with bumps over a square sized for ~1 mm spacing at 100k.
fn scan(n: usize, seed: u64) -> Vec<Point3<f32>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let half = 0.16 * (n as f32 / 100_000.0).sqrt();
    (0..n)
        .map(|_| {
            let (x, y) = (rng.random_range(-half..half), rng.random_range(-half..half));
            Point3::new(x, y, 0.5 + 0.01 * (40.0 * x).sin() * (30.0 * y).cos())
        })
        .collect()
}

fn median_ms(repeats: usize, mut f: impl FnMut()) -> f64 {
    let t: focusreg::stats::Timings = (0..repeats.max(1))
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.median_ms()
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if let Some(n) = args.threads {
        rayon::ThreadPoolBuilder::new().num_threads(n).build_global()?;
    }
    println!("threads: {}, repeats: {} (median ms)", rayon::current_num_threads(), args.repeats);
    println!("{:<34} {:>10} {:>12}", "kernel", "points", "ms");
    for &n in &args.points {
        let pts = scan(n, 1);
        let spacing = 0.32 / 100_000f32.sqrt(); // ~1 mm
        let row = |name: &str, ms: f64| println!("{name:<34} {n:>10} {ms:>12.1}");
        let r = args.repeats;

        row("kd-tree build", median_ms(r, || drop(KdIndex::new(&pts))));
        let index = KdIndex::new(&pts);
        row(
            "kNN k=16, every point",
            median_ms(r, || {
                use rayon::prelude::*;
                let total: usize = pts.par_iter().map(|p| index.knn(p, 16).len()).sum();
                assert_eq!(total, 16 * n);
            }),
        );
        // The ICP query: the nearest point within 1.5 spacings of a point near the surface.
        let near: Vec<Point3<f32>> = pts.iter().map(|p| p + Vector3::new(0.0, 0.0, 0.4 * spacing)).collect();
        let bounded = |nb: Option<focusreg::geometry::Neighbor>| nb.filter(|n| n.distance <= 1.5 * spacing);
        row(
            "nearest (k-d tree), all pts",
            median_ms(r, || {
                use rayon::prelude::*;
                let found = near.par_iter().filter(|p| bounded(index.nearest(p)).is_some()).count();
                assert!(found > n / 2);
            }),
        );
        row("grid build (2-spacing cells)", median_ms(r, || drop(GridIndex::new(&pts, 2.0 * spacing))));
        let grid = GridIndex::new(&pts, 2.0 * spacing);
        row(
            "nearest <= 1.5 sp (grid), all pts",
            median_ms(r, || {
                use rayon::prelude::*;
                let found =
                    near.par_iter().filter(|p| grid.nearest_within(p, 1.5 * spacing).is_some()).count();
                assert!(found > n / 2);
            }),
        );
        row(
            "radius 3 mm, every point",
            median_ms(r, || {
                use rayon::prelude::*;
                let total: usize = pts.par_iter().map(|p| index.within(p, 3.0 * spacing).len()).sum();
                assert!(total >= n);
            }),
        );
        row("voxel grid 2 mm", median_ms(r, || drop(voxel_grid_indexed(&pts, 2.0 * spacing as f64))));
        row(
            "normals k=16 (PCA)",
            median_ms(r, || {
                drop(estimate_normals(
                    &pts,
                    &pts,
                    &index,
                    NormalParams { k: 16, radius: None },
                    Point3::origin(),
                ))
            }),
        );
        let grid = voxel_grid_indexed(&pts, 2.0 * spacing as f64).points;
        // The scene's normals: 12 neighbours within 3 voxels on the voxel-level points.
        let (voxel, grid_index) = (2.0 * spacing, KdIndex::new(&grid));
        row(
            "normals k=12 r=3 voxels on 2 mm grid, k-d tree",
            median_ms(r, || {
                drop(estimate_normals(
                    &grid,
                    &grid,
                    &grid_index,
                    NormalParams { k: 12, radius: Some(3.0 * voxel) },
                    Point3::origin(),
                ))
            }),
        );
        row(
            "normals k=12 r=3 voxels on 2 mm grid, cell grid",
            median_ms(r, || drop(estimate_normals_within(&grid, 12, 3.0 * voxel, Point3::origin()))),
        );
        row(
            "  its neighbour search only",
            median_ms(r, || {
                use rayon::prelude::*;
                let cells = GridIndex::new(&grid, 3.0 * voxel);
                let total: usize = grid.par_iter().map(|p| cells.knn_within(p, 12, 3.0 * voxel).len()).sum();
                assert!(total >= grid.len());
            }),
        );
        row("DBSCAN eps 3 mm on 2 mm grid", median_ms(r, || drop(dbscan(&grid, 3.0 * spacing, 4))));
        row(
            "ball query r=2 cm cap 4096 x100",
            median_ms(r, || {
                for k in 0..100 {
                    drop(ball_query(&index, &pts[k * (n / 100)], 0.02, 4096, k as u64));
                }
            }),
        );
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let gt = Pose::from_parts(Translation3::new(0.01, -0.02, 0.03), random_rotation(&mut rng));
        let src: Vec<Point3<f32>> = pts.iter().step_by((n / 1000).max(1)).copied().collect();
        let dst = transform_points(&gt, &src);
        row(
            "Procrustes 1000 pairs x100",
            median_ms(r, || {
                for _ in 0..100 {
                    std::hint::black_box(weighted_procrustes(&src, &dst, None));
                }
            }),
        );
        let normals =
            estimate_normals(&pts, &pts, &index, NormalParams { k: 16, radius: None }, Point3::origin());
        let target = IcpTarget { points: &pts, normals: &normals.normals, index: &index };
        let model: Vec<Point3<f32>> = pts.iter().step_by((n / 2000).max(1)).copied().collect();
        let init = Pose::from_parts(
            Translation3::new(0.002, -0.001, 0.001),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 2f64.to_radians()),
        );
        row(
            "ICP point-to-plane 2000 pts",
            median_ms(r, || {
                std::hint::black_box(icp_point_to_plane(
                    &model,
                    &target,
                    init,
                    &IcpParams::for_voxel(2.0 * spacing),
                ));
            }),
        );
    }
    time_vote(args.repeats);
    time_focus_network(&args);
    Ok(())
}

/// Times point-pair voting as matching runs it on one proposal: the built-in bracket's table,
/// a crop holding the part and a neighbour copy half a diameter away, every third point a
/// reference. The whole-bench times on a shared machine swing by a third from run to run; a
/// kernel's median over repeats in one process shows changes of a few percent.
fn time_vote(repeats: usize) {
    use focusreg::deadline::Deadline;
    use focusreg::features::ppf_vote::{VoteModel, VoteParams, VoteScene, partner_index, vote};
    use focusreg::geometry::transform::rotate_vectors;
    use focusreg::model::{PrepareParams, PreparedModel};
    let Some(mesh) = focusreg::synth::shapes::builtin("builtin:bracket") else {
        return println!("PPF vote: not timed (no built-in bracket)");
    };
    let model = match PreparedModel::prepare(&mesh, &PrepareParams::default()) {
        Ok(m) => m,
        Err(e) => return println!("PPF vote: not timed ({e})"),
    };
    let (mp, mn) = (&model.ppf_points.points, model.ppf_points.normals.as_deref().unwrap_or_default());
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut points = Vec::new();
    let mut normals = Vec::new();
    for shift in [0.0, 0.5 * model.diameter] {
        let pose = Pose::from_parts(Translation3::new(shift, 0.0, 0.5), random_rotation(&mut rng));
        points.extend(transform_points(&pose, mp));
        normals.extend(rotate_vectors(&pose, mn));
    }
    let index = partner_index(&points);
    let scene = VoteScene { points: &points, normals: &normals, index: index.as_ref() };
    let vm = VoteModel { table: &model.ppf, points: mp, normals: mn, diameter: model.diameter as f32 };
    let refs: Vec<usize> = (0..points.len()).step_by(3).collect();
    let params = VoteParams { peaks_per_ref: 3, ..VoteParams::default() };
    let ms = median_ms(repeats.max(9), || {
        std::hint::black_box(vote(&scene, &vm, &refs, &params, Deadline::NONE).ok());
    });
    println!("{:<34} {:>10} {ms:>12.1}", "PPF vote, bracket crop (refs / 3)", points.len());
}
