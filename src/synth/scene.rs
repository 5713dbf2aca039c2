//! One simulated scene in memory: bin, camera, pile, rendering and ground truth, without files
//! (the writer turns it into `scene.ply` + `gt.json`; training code can use it directly).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::bin::{BinSpec, Intrinsics, camera_height_for_bin, t_cam_world};
use super::placement::{BodyKind, Pile, PlacementParams, drop_pile};
use super::render::{LABEL_BACKGROUND, RenderItem, Scan, back_project, coverage, render};
use crate::cloud::Mesh;
use crate::geometry::Pose;

/// Camera and bin of a scene: fixed per object (the bin is sized for the object's largest pile).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Setup {
    pub bin: BinSpec,
    pub intrinsics: Intrinsics,
    /// Camera height above the bin floor, metres.
    pub cam_height: f64,
    /// Bin frame to camera frame.
    pub t_cam_world: Pose,
    pub fov_vertical_deg: f64,
}

impl Setup {
    /// Camera straight down over the bin centre, high enough that the outer rim spans `fill` of
    /// the image.
    pub fn new(bin: BinSpec, res: (u32, u32), fov_vertical_deg: f64, fill: f64) -> Self {
        let cam_height = camera_height_for_bin(&bin, fov_vertical_deg, res, fill);
        Self {
            bin,
            intrinsics: Intrinsics::from_fov(res.0, res.1, fov_vertical_deg),
            cam_height,
            t_cam_world: t_cam_world(cam_height),
            fov_vertical_deg,
        }
    }
}

/// What varies per scene besides the seed.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneParams {
    /// Gaussian depth noise, metres.
    pub noise_sigma: f64,
    /// Distractor primitives dropped with the copies (not in the ground truth).
    pub clutter: usize,
    /// Other parts dropped with the copies, one copy each (not in the ground truth).
    pub distractors: Vec<Mesh>,
    /// The sensor's artefacts beyond Gaussian noise.
    pub sensor: SensorParams,
    pub placement: PlacementParams,
}

impl Default for SceneParams {
    fn default() -> Self {
        Self {
            noise_sigma: 0.0003,
            clutter: 0,
            distractors: Vec::new(),
            sensor: SensorParams::default(),
            placement: PlacementParams::default(),
        }
    }
}

/// What real depth cameras add to a clean depth image (all off by default, so that sets made
/// without them stay byte-identical).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SensorParams {
    /// Depth step, metres (0: none): structured-light and stereo cameras quantise disparity.
    pub quantization: f64,
    /// Probability that a pixel on the far side of a depth edge (over 3 mm) returns a mixed
    /// depth between the two surfaces (a flying pixel), as time-of-flight and stereo do.
    pub flying_pixels: f64,
    /// Incidence angle (degrees between the ray and the surface normal) beyond which returns
    /// start to drop out, all of them 10 degrees further (0: none): grazing surfaces give holes.
    pub grazing_deg: f64,
}

/// Ground truth of one copy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimInstance {
    pub id: usize,
    /// Model to camera.
    pub pose: Pose,
    /// Points of the scan on this copy (= its visible pixels).
    pub visible_points: usize,
    /// Pixels it covers rendered alone (BOP `px_count_all`).
    pub px_count_all: usize,
}

impl SimInstance {
    /// visible / alone (0 for a copy outside the image).
    pub fn visib_fract(&self) -> f64 {
        if self.px_count_all == 0 { 0.0 } else { self.visible_points as f64 / self.px_count_all as f64 }
    }
}

/// A simulated scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SimScene {
    pub seed: u64,
    /// Camera-frame points, row-major pixel order; `scan.labels` holds instance ids, -1 for the
    /// bin and distractors.
    pub scan: Scan,
    pub instances: Vec<SimInstance>,
    pub pile: Pile,
    pub num_instance_points: usize,
}

/// Random streams of one seed: the copy count, the pile and the depth noise are drawn from
/// separate ChaCha8 streams, so changing the noise keeps the poses.
pub fn stream(seed: u64, which: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(which);
    r
}

pub const STREAM_COUNT: u64 = 0;
pub const STREAM_PILE: u64 = 1;
pub const STREAM_NOISE: u64 = 2;
/// Which distractors a scene gets (the writer draws them).
pub const STREAM_DISTRACTORS: u64 = 3;
/// The sensor artefacts.
pub const STREAM_SENSOR: u64 = 4;

/// Drops `n` copies of `model` (plus clutter), renders the scene and every copy alone, and
/// back-projects the noisy depth. Deterministic for (`model`, `n`, `seed`, `setup`, `params`).
pub fn simulate(model: &Mesh, n: usize, seed: u64, setup: &Setup, params: &SceneParams) -> SimScene {
    let pile = drop_pile(
        model,
        n,
        params.clutter,
        &params.distractors,
        &setup.bin,
        &params.placement,
        &mut stream(seed, STREAM_PILE),
    );
    let bin_meshes = setup.bin.meshes();
    let mut items: Vec<RenderItem> = bin_meshes
        .iter()
        .map(|m| RenderItem { mesh: m, pose: setup.t_cam_world, label: LABEL_BACKGROUND })
        .collect();
    for (b, m) in pile.meshes(model) {
        let label = match b.kind {
            BodyKind::Instance(k) => k as i32,
            BodyKind::Clutter(_) => LABEL_BACKGROUND,
        };
        items.push(RenderItem { mesh: m, pose: setup.t_cam_world * b.pose, label });
    }
    let k = &setup.intrinsics;
    let mut img = render(&items, k);
    if params.sensor != SensorParams::default() {
        super::render::sensor_artefacts(&mut img, k, &params.sensor, &mut stream(seed, STREAM_SENSOR));
    }
    let mut scan = back_project(&img, k, params.noise_sigma, &mut stream(seed, STREAM_NOISE));
    if params.sensor.quantization > 0.0 {
        super::render::quantize(&mut scan, params.sensor.quantization);
    }
    let poses: Vec<Pose> = pile.instance_poses().iter().map(|p| setup.t_cam_world * p).collect();
    let alone: Vec<usize> = poses.par_iter().map(|p| coverage(model, p, k)).collect();
    let mut visible = vec![0usize; poses.len()];
    for &l in &scan.labels {
        if l >= 0 {
            visible[l as usize] += 1;
        }
    }
    let instances = poses
        .iter()
        .enumerate()
        .map(|(id, &pose)| SimInstance { id, pose, visible_points: visible[id], px_count_all: alone[id] })
        .collect();
    SimScene { seed, scan, instances, pile, num_instance_points: visible.iter().sum() }
}

/// A scene of `n` copies of `model` in a bin sized for them, 640x480 with the default camera:
/// the quick in-memory scene used for warm-up and examples.
pub fn quick_scene(model: &Mesh, n: usize, seed: u64) -> SimScene {
    let (lo, hi) = crate::geometry::sampling::bounds(&model.vertices);
    let e = (hi - lo).cast::<f64>();
    let bin = BinSpec { inner: super::bin::bin_for([e.x, e.y, e.z], n.max(1)), wall: 0.008 };
    let setup = Setup::new(bin, (640, 480), 40.0, 0.64);
    simulate(model, n, seed, &setup, &SceneParams::default())
}

/// The service's warm-up scene: two copies of `model` at 320x240, a quarter of the pixels of
/// [`quick_scene`], so that a start-up registration through every stage takes a fraction of
/// a second. Deterministic.
pub fn warm_up_scene(model: &Mesh) -> Vec<nalgebra::Point3<f32>> {
    let (lo, hi) = crate::geometry::sampling::bounds(&model.vertices);
    let e = (hi - lo).cast::<f64>();
    let bin = BinSpec { inner: super::bin::bin_for([e.x, e.y, e.z], 2), wall: 0.008 };
    let setup = Setup::new(bin, (320, 240), 40.0, 0.64);
    simulate(model, 2, 1, &setup, &SceneParams::default()).scan.points
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::sampling::ModelSize;
    use crate::synth::bin::{WALL_M, bin_for};
    use crate::synth::shapes::Part;

    fn setup_for(model: &Mesh, n_max: usize) -> Setup {
        let e = ModelSize::of_mesh(model).extents;
        Setup::new(BinSpec { inner: bin_for([e.x, e.y, e.z], n_max), wall: WALL_M }, (640, 480), 40.0, 0.64)
    }

    #[test]
    fn scene_counts_are_consistent() {
        let model = Part::builtin("nut").unwrap().mesh();
        let setup = setup_for(&model, 20);
        let s = simulate(&model, 12, 7, &setup, &SceneParams { clutter: 2, ..Default::default() });
        assert_eq!(s.instances.len(), 12);
        assert_eq!(s.scan.points.len(), s.scan.labels.len());
        let labelled = s.scan.labels.iter().filter(|&&l| l >= 0).count();
        assert_eq!(labelled, s.num_instance_points);
        assert_eq!(s.instances.iter().map(|i| i.visible_points).sum::<usize>(), s.num_instance_points);
        for i in &s.instances {
            assert!(i.visible_points <= i.px_count_all, "{i:?}");
        }
        // Most copies are at least partly visible; the rim framing gives bench-like point counts
        // (the outer rim covers 0.64^2 of the image at rim height, the floor a bit less).
        assert!(s.instances.iter().filter(|i| i.visib_fract() > 0.5).count() >= 4);
        let n = s.scan.points.len();
        assert!((90_000..160_000).contains(&n), "{n} points");
        // Everything is in front of the camera and no farther than the floor (plus noise).
        for p in &s.scan.points {
            assert!(p.z > 0.0 && (p.z as f64) < setup.cam_height + 0.002 + 0.008, "{p}");
        }
    }

    #[test]
    fn same_seed_same_scene() {
        let model = Part::builtin("bracket").unwrap().mesh();
        let setup = setup_for(&model, 10);
        let p = SceneParams::default();
        let a = simulate(&model, 6, 11, &setup, &p);
        assert_eq!(a, simulate(&model, 6, 11, &setup, &p));
        assert_ne!(a.scan.points, simulate(&model, 6, 12, &setup, &p).scan.points);
        // Noise comes from its own stream: poses do not depend on it.
        let quiet = simulate(&model, 6, 11, &setup, &SceneParams { noise_sigma: 0.0, ..p.clone() });
        assert_eq!(
            quiet.instances.iter().map(|i| i.pose).collect::<Vec<_>>(),
            a.instances.iter().map(|i| i.pose).collect::<Vec<_>>()
        );
    }

    /// Timing of a bench-sized scene: 20 copies of a ~5k-triangle model at 640 x 480.
    #[test]
    fn timing_20_instances_of_5k_triangles() {
        let model = Part::Cylinder { radius: 0.012, height: 0.05, segments: 1250 }.mesh();
        assert!(model.faces.len() >= 5000);
        let setup = setup_for(&model, 20);
        let t = std::time::Instant::now();
        let s = simulate(&model, 20, 3, &setup, &SceneParams::default());
        let dt = t.elapsed().as_secs_f64();
        eprintln!("20 x {} triangles: {} points in {dt:.3}s", model.faces.len(), s.scan.points.len());
        assert!(dt < 5.0, "{dt}s (release target: well under 1 s)");
    }
}
