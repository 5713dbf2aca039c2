//! The model as a scan would show it: the samples visible from each of a fixed set of view
//! directions, each view one model side of the matching network.
//!
//! A scan shows one side of a part, but the whole model's convolution neighbourhoods also hold
//! the surface behind it, so the two sides' local features differ even under the right pose
//! (BENCHMARKS.md section 34: the model cut to what the scan shows learns 2.5 times the
//! recall in a quarter of the steps). The true view is the answer, so serving matches each
//! proposal against every view and lets verification choose; training pairs each crop with
//! the view nearest its camera ([`nearest_view`]).

use nalgebra::{Point3, Vector3};
use rustc_hash::FxHashMap;

use super::config::FocusNetConfig;
use super::focuser::to_diameters;
use super::match_inputs::MatchSide;
use crate::model::PreparedModel;

/// `n` directions spread evenly over the sphere (a Fibonacci lattice): deterministic, so a
/// view index means the same direction in training data and in serving.
pub fn view_directions(n: usize) -> Vec<Vector3<f64>> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - (2.0 * i as f64 + 1.0) / n as f64;
            let r = (1.0 - z * z).max(0.0).sqrt();
            let phi = golden * i as f64;
            Vector3::new(r * phi.cos(), r * phi.sin(), z)
        })
        .collect()
}

/// Of `views` (one per [`view_directions`]`(views.len())`, `None` where a view shows too
/// little), the one whose direction is nearest `toward_camera` (model frame, from the part to
/// the camera).
pub fn nearest_view<T>(views: &[Option<T>], toward_camera: &Vector3<f64>) -> Option<usize> {
    let dirs = view_directions(views.len());
    let u = toward_camera.normalize();
    (0..views.len())
        .filter(|&k| views[k].is_some())
        .max_by(|&a, &b| dirs[a].dot(&u).total_cmp(&dirs[b].dot(&u)))
}

/// Which of `points` (with outward `normals`, where given) an orthographic camera looking
/// along `-toward_camera` sees: facing it, and not behind the front surface of the
/// neighbouring image cells by more than `depth_tol` plus what its own surface's slope
/// explains over the lateral offset (a surface seen at a slant drops away across a cell; up to
/// 75 degrees). `cell` is the image's pixel, about the samples' spacing, so that the surface
/// leaves no holes for the far side to show through.
pub fn visible_from(
    points: &[Point3<f32>],
    normals: &[Vector3<f32>],
    toward_camera: &Vector3<f64>,
    cell: f64,
    depth_tol: f64,
) -> Vec<bool> {
    let w = toward_camera.normalize();
    // An image plane basis (a, b) orthogonal to the viewing direction.
    let helper = if w.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let a = w.cross(&helper).normalize();
    let b = w.cross(&a);
    // (image position, depth along `w`: larger is nearer the camera)
    let projected: Vec<((f64, f64), f64)> = points
        .iter()
        .map(|p| {
            let v = p.coords.cast::<f64>();
            ((v.dot(&a), v.dot(&b)), v.dot(&w))
        })
        .collect();
    let pixel = |(x, y): (f64, f64)| ((x / cell).floor() as i64, (y / cell).floor() as i64);
    // The nearest point per pixel: its image position and depth.
    let mut front: FxHashMap<(i64, i64), ((f64, f64), f64)> = FxHashMap::default();
    for &(xy, depth) in &projected {
        let e = front.entry(pixel(xy)).or_insert((xy, f64::NEG_INFINITY));
        if depth > e.1 {
            *e = (xy, depth);
        }
    }
    let max_slope = 75f64.to_radians().tan();
    projected
        .iter()
        .enumerate()
        .map(|(i, &(xy, depth))| {
            let slope = match normals.get(i).map(|n| n.cast::<f64>().normalize().dot(&w)) {
                Some(c) if c <= 0.0 => return false, // facing away
                Some(c) => ((1.0 - c * c).max(0.0).sqrt() / c).min(max_slope),
                None => max_slope,
            };
            let (u, v) = pixel(xy);
            (-1..=1).flat_map(|du| (-1..=1).map(move |dv| (u + du, v + dv))).all(|px| {
                front.get(&px).is_none_or(|&((x, y), d)| {
                    let lateral = ((x - xy.0).powi(2) + (y - xy.1).powi(2)).sqrt();
                    d - depth <= depth_tol + lateral * slope
                })
            })
        })
        .collect()
}

/// One model side per view direction (`None` for a view showing too little to build one),
/// in the frame and units of [`super::matcher::match_model_side`].
pub fn model_view_sides(model: &PreparedModel, cfg: &FocusNetConfig, views: usize) -> Vec<Option<MatchSide>> {
    let s = &model.samples;
    // Samples without normals (never from `PreparedModel::prepare`) face every way.
    let facing: Vec<Vector3<f32>>;
    let normals = match &s.normals {
        Some(n) => n.as_slice(),
        None => {
            facing = Vec::new();
            &facing
        }
    };
    view_directions(views)
        .iter()
        .map(|dir| {
            let seen = visible_from(&s.points, normals, dir, model.voxel, 2.0 * model.voxel);
            let pts: Vec<Point3<f32>> =
                s.points.iter().zip(&seen).filter(|(_, v)| **v).map(|(p, _)| *p).collect();
            MatchSide::build(&to_diameters(&pts, model.diameter), cfg)
        })
        .collect()
}

/// The model's center in the model side's frame (CAD frame, diameters): what the model's
/// center embedding measures distances from, as the crop's measures them from the proposal
/// center.
pub fn model_center(model: &PreparedModel) -> [f32; 3] {
    let c = model.center.coords / model.diameter;
    [c.x as f32, c.y as f32, c.z as f32]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directions_cover_the_sphere() {
        let dirs = view_directions(16);
        assert!(dirs.iter().all(|d| (d.norm() - 1.0).abs() < 1e-9));
        let mut present = vec![Some(()); 16];
        present[3] = None;
        // Every direction of a fine probe set lies within 40 degrees of a view (16 points cover
        // the sphere at best to about 34).
        for probe in view_directions(500) {
            let best = dirs.iter().map(|d| d.dot(&probe)).fold(f64::NEG_INFINITY, f64::max);
            assert!(
                best.acos().to_degrees() < 40.0,
                "{probe:?} is {:.1} deg from every view",
                best.acos().to_degrees()
            );
            assert!((dirs[nearest_view(&[Some(()); 16], &probe).unwrap()].dot(&probe) - best).abs() < 1e-12);
            assert_ne!(nearest_view(&present, &probe), Some(3), "a missing view is never chosen");
        }
    }

    #[test]
    fn a_sphere_shows_its_front_half_even_where_it_slants() {
        // 4000 samples about 0.028 apart on a unit-diameter sphere.
        let dirs = view_directions(4000);
        let pts: Vec<Point3<f32>> = dirs.iter().map(|d| Point3::from((d * 0.5).cast::<f32>())).collect();
        let nrm: Vec<Vector3<f32>> = dirs.iter().map(|d| d.cast::<f32>()).collect();
        for toward in [Vector3::new(0.0, 0.0, 1.0), Vector3::new(0.3, -0.8, 0.2)] {
            let seen = visible_from(&pts, &nrm, &toward, 0.028, 0.056);
            let n = seen.iter().filter(|v| **v).count() as f64 / pts.len() as f64;
            assert!((0.47..=0.5).contains(&n), "{n} of the sphere seen from {toward:?}");
        }
    }

    #[test]
    fn a_cube_seen_from_above_shows_its_top_not_its_bottom() {
        // Samples on the faces of a unit cube, 0.05 apart, with outward normals.
        let (mut pts, mut nrm) = (Vec::new(), Vec::new());
        for axis in 0..3 {
            for side in [-1.0f32, 1.0] {
                for i in 0..20 {
                    for j in 0..20 {
                        let (s, t) = (-0.475 + 0.05 * i as f32, -0.475 + 0.05 * j as f32);
                        let mut p = [0.0f32; 3];
                        p[axis] = 0.5 * side;
                        p[(axis + 1) % 3] = s;
                        p[(axis + 2) % 3] = t;
                        let mut n = [0.0f32; 3];
                        n[axis] = side;
                        pts.push(Point3::from(p));
                        nrm.push(Vector3::from(n));
                    }
                }
            }
        }
        let up = Vector3::new(0.0, 0.0, 1.0);
        let seen = visible_from(&pts, &nrm, &up, 0.05, 0.1);
        let count =
            |f: &dyn Fn(&Point3<f32>) -> bool| pts.iter().zip(&seen).filter(|(p, v)| **v && f(p)).count();
        assert_eq!(count(&|p| p.z > 0.49), 400, "the whole top face");
        assert_eq!(count(&|p| p.z < -0.49), 0, "none of the bottom");
        assert_eq!(count(&|p| p.z.abs() < 0.49), 0, "the sides are edge-on");
        // Tilted 45 degrees about x, the top and one side show, the rest not.
        let tilted = Vector3::new(0.0, -1.0, 1.0);
        let seen = visible_from(&pts, &nrm, &tilted, 0.05, 0.1);
        let on =
            |f: &dyn Fn(&Point3<f32>) -> bool| pts.iter().zip(&seen).filter(|(p, v)| **v && f(p)).count();
        assert!(on(&|p| p.z > 0.49) > 380 && on(&|p| p.y < -0.49) > 380);
        assert_eq!(on(&|p| p.z < -0.49) + on(&|p| p.y > 0.49) + on(&|p| p.x.abs() > 0.49), 0);
    }
}
