//! Piles of parts in the bin without a physics engine.
//!
//! Each body gets a uniformly random orientation, then is dropped straight down onto a height
//! field of what is already there (the floor and every body placed before it) and stops at first
//! contact, `clearance` above it. The height field is built from dense surface samples (plus the
//! mesh vertices) of the placed bodies; the body's own samples are compared with the field
//! dilated by one cell, so that surfaces between samples cannot slip through. Several random x, y
//! are tried per body, the best slid downhill, and the lowest resting place kept, which fills
//! hollows roughly the way gravity would without biasing the orientation (optionally several
//! orientations compete too, see [`PlacementParams::orientation_tries`]). Bodies never leave the
//! bin: the footprint of every copy stays inside the inner walls, so `n_fell_out` is always 0.
//!
//! The result is not a physically stable pile (a body rests on its first contact point), but it
//! is free of interpenetration, which is what ground truth needs.

use nalgebra::{Point3, Translation3, Vector3};
use rand::Rng;
use rayon::prelude::*;

use super::bin::BinSpec;
use super::shapes::{box_mesh, cylinder};
use crate::cloud::Mesh;
use crate::geometry::Pose;
use crate::geometry::sampling::{ModelSize, bounds, sample_surface};
use crate::geometry::transform::random_rotation;

/// Settings of the drop.
#[derive(Debug, Clone, PartialEq)]
pub struct PlacementParams {
    /// Gap left between a body and what it rests on (and the walls), metres; at least half a
    /// height-field cell is used.
    pub clearance: f64,
    /// Random x, y positions tried per body; the lowest resting one wins.
    pub xy_tries: usize,
    /// Local downhill moves after the random tries (4 candidates each, step halving from a
    /// quarter of the largest extent when none is lower).
    pub slide_steps: usize,
    /// Random orientations tried per body; the one resting with the lowest centre wins. 1 (the
    /// default) keeps orientations uniform; more favours flat-lying poses, as gravity would.
    pub orientation_tries: usize,
    /// Height-field cell in metres; `None`: diameter / 60, within 0.25-4 mm.
    pub cell: Option<f64>,
}

impl Default for PlacementParams {
    fn default() -> Self {
        Self { clearance: 0.0003, xy_tries: 32, slide_steps: 24, orientation_tries: 1, cell: None }
    }
}

/// What a placed body is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BodyKind {
    /// Copy `k` of the model: its instance id (the drop order is shuffled).
    Instance(usize),
    /// Distractor `k` of [`Pile::clutter`].
    Clutter(usize),
}

/// A body at rest: its mesh frame to the bin frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlacedBody {
    pub kind: BodyKind,
    pub pose: Pose,
}

/// The bodies in drop order, and the distractor meshes they refer to.
#[derive(Debug, Clone, PartialEq)]
pub struct Pile {
    pub bodies: Vec<PlacedBody>,
    pub clutter: Vec<Mesh>,
    /// Height-field cell used, metres.
    pub cell: f64,
    /// Highest point of the pile, metres above the floor.
    pub top: f64,
}

impl Pile {
    /// Poses of the model copies, by instance number.
    pub fn instance_poses(&self) -> Vec<Pose> {
        let mut out: Vec<(usize, Pose)> = self
            .bodies
            .iter()
            .filter_map(|b| match b.kind {
                BodyKind::Instance(k) => Some((k, b.pose)),
                BodyKind::Clutter(_) => None,
            })
            .collect();
        out.sort_by_key(|x| x.0);
        out.into_iter().map(|x| x.1).collect()
    }

    /// Every body with its mesh (the model for instances).
    pub fn meshes<'a>(&'a self, model: &'a Mesh) -> impl Iterator<Item = (&'a PlacedBody, &'a Mesh)> + 'a {
        self.bodies.iter().map(move |b| match b.kind {
            BodyKind::Instance(_) => (b, model),
            BodyKind::Clutter(k) => (b, &self.clutter[k]),
        })
    }
}

/// Uniform in [lo, hi) from the raw ChaCha stream (value-stable across `rand` releases, unlike
/// the range samplers).
pub(crate) fn uniform<R: Rng + ?Sized>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    lo + (hi - lo) * rng.random::<f64>()
}

/// Integer in 0..n (n > 0) from the raw stream.
pub(crate) fn index<R: Rng + ?Sized>(rng: &mut R, n: usize) -> usize {
    ((rng.random::<f64>() * n as f64) as usize).min(n - 1)
}

/// A random distractor comparable to a part whose largest extent is `size`: a box or a cylinder.
pub fn random_distractor<R: Rng + ?Sized>(rng: &mut R, size: f64) -> Mesh {
    if rng.random::<f64>() < 0.5 {
        box_mesh([
            uniform(rng, 0.4, 0.9) * size,
            uniform(rng, 0.3, 0.8) * size,
            uniform(rng, 0.2, 0.6) * size,
        ])
    } else {
        cylinder(uniform(rng, 0.15, 0.35) * size, uniform(rng, 0.4, 1.0) * size, 32)
    }
}

/// Max-height grid over the bin's inner footprint.
struct HeightField {
    x0: f64,
    y0: f64,
    cell: f64,
    /// 1 / cell.
    inv: f64,
    nx: usize,
    ny: usize,
    h: Vec<f64>,
    /// `h` dilated by one cell (3 x 3 max), what new bodies are tested against.
    dilated: Vec<f64>,
}

impl HeightField {
    fn new(half: [f64; 2], cell: f64) -> Self {
        let nx = ((2.0 * half[0] / cell).ceil() as usize).max(1);
        let ny = ((2.0 * half[1] / cell).ceil() as usize).max(1);
        Self {
            x0: -half[0],
            y0: -half[1],
            cell,
            inv: 1.0 / cell,
            nx,
            ny,
            h: vec![0.0; nx * ny],
            dilated: vec![0.0; nx * ny],
        }
    }

    #[inline]
    fn cell_of(&self, x: f64, y: f64) -> usize {
        // Float-to-int casts saturate (negative -> 0), so only the upper bound needs a clamp.
        let i = (((x - self.x0) * self.inv) as usize).min(self.nx - 1);
        let j = (((y - self.y0) * self.inv) as usize).min(self.ny - 1);
        j * self.nx + i
    }

    fn update_dilated(&mut self) {
        let (nx, ny) = (self.nx, self.ny);
        for j in 0..ny {
            for i in 0..nx {
                let mut m = f64::NEG_INFINITY;
                for jj in j.saturating_sub(1)..=(j + 1).min(ny - 1) {
                    for ii in i.saturating_sub(1)..=(i + 1).min(nx - 1) {
                        m = m.max(self.h[jj * nx + ii]);
                    }
                }
                self.dilated[j * nx + i] = m;
            }
        }
    }
}

/// A body ready to drop: its mesh's samples and vertices in the mesh frame.
struct Shape {
    samples: Vec<Vector3<f64>>,
    vertices: Vec<Vector3<f64>>,
    /// Mean of the surface samples (the height that ranks orientation candidates).
    centroid: Vector3<f64>,
}

impl Shape {
    fn new<R: Rng + ?Sized>(mesh: &Mesh, cell: f64, rng: &mut R) -> Self {
        // Sample spacing about half a cell: every cell a surface crosses gets samples.
        let area = mesh.surface_area();
        let n = ((4.0 * area / (cell * cell)).ceil() as usize).clamp(4_000, 150_000);
        let cloud = sample_surface(mesh, n, rng.random::<u64>());
        let vertices: Vec<Vector3<f64>> = mesh.vertices.iter().map(|p| p.coords.cast::<f64>()).collect();
        let mut samples: Vec<Vector3<f64>> = cloud.points.iter().map(|p| p.coords.cast::<f64>()).collect();
        let centroid = samples.iter().sum::<Vector3<f64>>() / samples.len().max(1) as f64;
        samples.extend(&vertices);
        Self { samples, vertices, centroid }
    }
}

/// The lowest point of each `cell` x `cell` column of a point set (in x, y), in a fixed order.
fn lowest_per_column(pts: &[Vector3<f64>], cell: f64) -> Vec<Vector3<f64>> {
    let mut low: std::collections::BTreeMap<(i64, i64), Vector3<f64>> = std::collections::BTreeMap::new();
    for p in pts {
        let key = ((p.x / cell).floor() as i64, (p.y / cell).floor() as i64);
        low.entry(key)
            .and_modify(|q| {
                if p.z < q.z {
                    *q = *p
                }
            })
            .or_insert(*p);
    }
    low.into_values().collect()
}

/// Where a body with orientation `rot` comes to rest: the best of the random x, y tries, slid
/// downhill, then settled with every sample. Returns x, y, z of the mesh origin and the rotated
/// samples.
fn settle<R: Rng + ?Sized>(
    shape: &Shape,
    rot: nalgebra::UnitQuaternion<f64>,
    field: &HeightField,
    clearance: f64,
    largest: f64,
    params: &PlacementParams,
    rng: &mut R,
) -> (f64, f64, f64, Vec<Vector3<f64>>) {
    let (cell, half) = (field.cell, [-field.x0, -field.y0]);
    let samples: Vec<Vector3<f64>> = shape.samples.iter().map(|s| rot * s).collect();
    let verts: Vec<Point3<f32>> =
        shape.vertices.iter().map(|v| Point3::from((rot * v).cast::<f32>())).collect();
    let (lo, hi) = bounds(&verts);
    // Range of the mesh origin that keeps the footprint inside the inner walls.
    let range = |lo: f32, hi: f32, half: f64| {
        let (a, b) = (-half + clearance - lo as f64, half - clearance - hi as f64);
        if a <= b { (a, b) } else { ((a + b) / 2.0, (a + b) / 2.0) }
    };
    let (rx, ry) = (range(lo.x, hi.x, half[0]), range(lo.y, hi.y, half[1]));
    // Lowest origin height at which every sample is `clearance` above the dilated field.
    let rest_of = |pts: &[Vector3<f64>], x: f64, y: f64| {
        pts.iter()
            .map(|s| field.dilated[field.cell_of(x + s.x, y + s.y)] + clearance - s.z)
            .fold(f64::NEG_INFINITY, f64::max)
    };
    // The search ranks positions with the body's underside only (the lowest sample per
    // half-cell column); the chosen one is then settled with every sample.
    let underside = lowest_per_column(&samples, 0.5 * cell);
    let rest = |x: f64, y: f64| rest_of(&underside, x, y);
    let clamp = |v: f64, r: (f64, f64)| v.clamp(r.0, r.1);
    // Positions are drawn first (fixed order in the stream), then scored in parallel.
    let tries: Vec<(f64, f64)> =
        (0..params.xy_tries.max(1)).map(|_| (uniform(rng, rx.0, rx.1), uniform(rng, ry.0, ry.1))).collect();
    let scored: Vec<f64> = tries.par_iter().map(|&(x, y)| rest(x, y)).collect();
    let mut best: Option<(f64, f64, f64)> = None;
    for (&(x, y), &z) in tries.iter().zip(&scored) {
        if best.is_none_or(|b| z < b.2) {
            best = Some((x, y, z));
        }
    }
    // Slide downhill: random nearby moves that lower the body, with a shrinking step (the
    // body keeps its orientation, as a part sliding off a heap would roughly).
    let mut step = 0.25 * largest;
    for _ in 0..params.slide_steps {
        let (bx, by, bz) = best.expect("at least one try");
        let mut improved = false;
        let moves: Vec<(f64, f64)> = (0..4)
            .map(|_| {
                let a = uniform(rng, 0.0, std::f64::consts::TAU);
                (clamp(bx + step * a.cos(), rx), clamp(by + step * a.sin(), ry))
            })
            .collect();
        let scored: Vec<f64> = moves.par_iter().map(|&(x, y)| rest(x, y)).collect();
        for (&(x, y), &z) in moves.iter().zip(&scored) {
            if z < bz - 1e-9 && best.is_none_or(|b| z < b.2) {
                best = Some((x, y, z));
                improved = true;
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    let (x, y, _) = best.expect("at least one try");
    let z = rest_of(&samples, x, y);
    (x, y, z, samples)
}

/// Drops `n` copies of `model`, `n_clutter` random distractors and one copy of each mesh of
/// `distractors` (all interleaved at random) into the bin. Deterministic for the state of
/// `rng`; without `distractors` the draws are those of a pile without them.
pub fn drop_pile<R: Rng + ?Sized>(
    model: &Mesh,
    n: usize,
    n_clutter: usize,
    distractors: &[Mesh],
    bin: &BinSpec,
    params: &PlacementParams,
    rng: &mut R,
) -> Pile {
    let size = ModelSize::of_mesh(model);
    let cell = params.cell.unwrap_or((size.diameter / 60.0).clamp(0.00025, 0.004));
    let clearance = params.clearance.max(0.5 * cell);
    let largest = size.extents.max();
    let mut clutter: Vec<Mesh> = (0..n_clutter).map(|_| random_distractor(rng, largest)).collect();
    clutter.extend(distractors.iter().cloned());
    let n_clutter = clutter.len();
    let model_shape = Shape::new(model, cell, rng);
    let clutter_shapes: Vec<Shape> = clutter.iter().map(|m| Shape::new(m, cell, rng)).collect();

    // Drop order: copies and distractors shuffled (Fisher-Yates on the raw stream).
    let mut order: Vec<BodyKind> =
        (0..n).map(BodyKind::Instance).chain((0..n_clutter).map(BodyKind::Clutter)).collect();
    for i in (1..order.len()).rev() {
        order.swap(i, index(rng, i + 1));
    }

    let half = bin.half_inner();
    let mut field = HeightField::new(half, cell);
    let mut bodies = Vec::with_capacity(order.len());
    let mut top = 0.0f64;
    for kind in order {
        let shape = match kind {
            BodyKind::Instance(_) => &model_shape,
            BodyKind::Clutter(k) => &clutter_shapes[k],
        };
        // Orientation candidates (one by default: uniform orientations); with more, the one whose
        // centre rests lowest wins, which favours flat-lying poses as gravity would.
        let mut chosen: Option<(f64, Pose, Vec<Vector3<f64>>)> = None;
        for _ in 0..params.orientation_tries.max(1) {
            let rot = random_rotation(rng);
            let (x, y, z, samples) = settle(shape, rot, &field, clearance, largest, params, rng);
            let centre_z = z + (rot * shape.centroid).z;
            if chosen.as_ref().is_none_or(|c| centre_z < c.0) {
                chosen = Some((centre_z, Pose::from_parts(Translation3::new(x, y, z), rot), samples));
            }
        }
        let (_, pose, samples) = chosen.expect("at least one orientation");
        let (x, y, z) = (pose.translation.x, pose.translation.y, pose.translation.z);
        for s in &samples {
            let c = field.cell_of(x + s.x, y + s.y);
            field.h[c] = field.h[c].max(z + s.z);
            top = top.max(z + s.z);
        }
        field.update_dilated();
        bodies.push(PlacedBody { kind, pose });
    }
    Pile { bodies, clutter, cell, top }
}

/// Ray-parity point-in-solid test for a closed mesh (an oblique ray, so that hits on edges and
/// vertices of axis-aligned parts are practically impossible).
pub fn contains(mesh: &Mesh, p: &Point3<f64>) -> bool {
    let d = Vector3::new(0.5123, 0.3311, 0.7915).normalize();
    let mut hits = 0usize;
    for f in 0..mesh.faces.len() {
        let [a, b, c] = mesh.triangle(f).map(|v| v.cast::<f64>());
        let (e1, e2) = (b - a, c - a);
        let h = d.cross(&e2);
        let det = e1.dot(&h);
        if det.abs() < 1e-20 {
            continue;
        }
        let s = p - a;
        let u = s.dot(&h) / det;
        let q = s.cross(&e1);
        let v = d.dot(&q) / det;
        if u >= 0.0 && v >= 0.0 && u + v <= 1.0 && e2.dot(&q) / det > 0.0 {
            hits += 1;
        }
    }
    hits % 2 == 1
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;
    use crate::geometry::transform::transform_points;
    use crate::synth::bin::{WALL_M, bin_for};
    use crate::synth::shapes::Part;

    fn bin_of(m: &Mesh, n: usize) -> BinSpec {
        let e = ModelSize::of_mesh(m).extents;
        BinSpec { inner: bin_for([e.x, e.y, e.z], n), wall: WALL_M }
    }

    /// No surface sample of one body lies inside another, and every body is inside the bin.
    fn check_pile(model: &Mesh, pile: &Pile, bin: &BinSpec) {
        let half = bin.half_inner();
        let placed: Vec<(Mesh, Vec<Point3<f32>>)> = pile
            .meshes(model)
            .enumerate()
            .map(|(i, (b, m))| {
                let mut world = m.clone();
                world.vertices = transform_points(&b.pose, &m.vertices);
                let samples = sample_surface(m, 1500, 100 + i as u64).points;
                (world, transform_points(&b.pose, &samples))
            })
            .collect();
        for (i, (mi, _)) in placed.iter().enumerate() {
            for v in &mi.vertices {
                assert!(
                    v.x.abs() as f64 <= half[0] && v.y.abs() as f64 <= half[1],
                    "body {i} leaves the bin: {v}"
                );
                assert!(v.z >= 0.0, "body {i} below the floor: {v}");
            }
        }
        let mut checked = 0;
        for (i, (_, si)) in placed.iter().enumerate() {
            for (j, (mj, _)) in placed.iter().enumerate() {
                if i == j {
                    continue;
                }
                let (lo, hi) = bounds(&mj.vertices);
                for p in si {
                    if p.x < lo.x || p.y < lo.y || p.z < lo.z || p.x > hi.x || p.y > hi.y || p.z > hi.z {
                        continue;
                    }
                    checked += 1;
                    assert!(!contains(mj, &p.cast::<f64>()), "sample {p} of body {i} is inside body {j}");
                }
            }
        }
        eprintln!(
            "{} bodies, {checked} samples tested inside bounding boxes, top {:.4}",
            placed.len(),
            pile.top
        );
    }

    #[test]
    fn piles_do_not_interpenetrate() {
        for (name, n, clutter, seed, tries) in
            [("bracket", 16, 0, 1u64, 1), ("nut", 20, 3, 2, 1), ("screw", 14, 2, 3, 1), ("tee", 14, 1, 4, 4)]
        {
            let model = Part::builtin(name).unwrap().mesh();
            let bin = bin_of(&model, n);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let params = PlacementParams { orientation_tries: tries, ..Default::default() };
            let pile = drop_pile(&model, n, clutter, &[], &bin, &params, &mut rng);
            assert_eq!(pile.bodies.len(), n + clutter);
            assert_eq!(pile.instance_poses().len(), n);
            assert_eq!(pile.clutter.len(), clutter);
            check_pile(&model, &pile, &bin);
            // Bodies rest on something: the lowest is near the floor and the pile is compact.
            let min_z = pile
                .meshes(&model)
                .map(|(b, m)| {
                    transform_points(&b.pose, &m.vertices).iter().map(|v| v.z).fold(f32::MAX, f32::min)
                })
                .fold(f32::MAX, f32::min);
            assert!(min_z < 0.002, "{name}: lowest body {min_z} above the floor");
            assert!(pile.top < 0.15, "{name}: pile top {}", pile.top);
        }
    }

    #[test]
    fn orientation_tries_flatten_the_pile() {
        let model = Part::builtin("nut").unwrap().mesh();
        let bin = bin_of(&model, 16);
        let mean_top = |tries: usize| {
            (0..4u64)
                .map(|seed| {
                    let params = PlacementParams { orientation_tries: tries, ..Default::default() };
                    drop_pile(&model, 16, 0, &[], &bin, &params, &mut ChaCha8Rng::seed_from_u64(seed)).top
                })
                .sum::<f64>()
                / 4.0
        };
        let (uniform, settled) = (mean_top(1), mean_top(6));
        assert!(settled < 0.85 * uniform, "pile top {settled:.4} with 6 tries vs {uniform:.4} with 1");
    }

    #[test]
    fn contains_detects_the_inside() {
        let m = box_mesh([0.02, 0.02, 0.02]);
        assert!(contains(&m, &Point3::new(0.0, 0.0, 0.0)));
        assert!(contains(&m, &Point3::new(0.0099, -0.0099, 0.0099)));
        assert!(!contains(&m, &Point3::new(0.0101, 0.0, 0.0)));
        let nut = Part::builtin("nut").unwrap().mesh();
        assert!(!contains(&nut, &Point3::origin()), "the hole is outside");
        assert!(contains(&nut, &Point3::new(0.010, 0.0, 0.0)));
    }

    #[test]
    fn drop_is_deterministic() {
        let model = Part::builtin("nut").unwrap().mesh();
        let bin = bin_of(&model, 10);
        let run = |seed| {
            drop_pile(
                &model,
                10,
                2,
                &[],
                &bin,
                &PlacementParams::default(),
                &mut ChaCha8Rng::seed_from_u64(seed),
            )
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5).bodies[0].pose, run(6).bodies[0].pose);
    }
}
