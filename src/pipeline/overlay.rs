//! A registration drawn as one coloured cloud: the scene in grey plus every instance as the
//! model's samples moved by its pose, one colour per instance, for MeshLab / CloudCompare
//! (`focusreg register --overlay`). The web viewer uses the same palette (`ui/app.js`).

use std::io::Write;

use crate::cloud::{PlyEncoding, PointCloud, write};
use crate::geometry::Pose;
use crate::geometry::transform::transform_points;

/// Colour of the scene points.
pub const SCENE_GREY: [u8; 3] = [150, 150, 150];

/// The colour of instance `k` (0-based): hues a golden-ratio turn apart, saturated, so that
/// neighbours in the list differ strongly and no instance is grey.
pub fn instance_colour(k: usize) -> [u8; 3] {
    const GOLDEN: f64 = 0.618_033_988_749_895;
    let h = (k as f64 * GOLDEN).fract() * 6.0;
    let (s, v) = (0.85, 0.95);
    let c = v * s;
    let x = c * (1.0 - (h % 2.0 - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    [r, g, b].map(|u| ((u + m) * 255.0).round() as u8)
}

/// The scene followed by each instance (its model's samples and its pose), and a colour per
/// point.
pub fn overlay(scene: &PointCloud, placed: &[(&PointCloud, Pose)]) -> (PointCloud, Vec<[u8; 3]>) {
    let mut points = Vec::with_capacity(scene.len() + placed.iter().map(|(m, _)| m.len()).sum::<usize>());
    let mut colours = Vec::with_capacity(points.capacity());
    points.extend_from_slice(&scene.points);
    colours.resize(scene.len(), SCENE_GREY);
    for (k, (model, pose)) in placed.iter().enumerate() {
        points.extend(transform_points(pose, &model.points));
        colours.resize(points.len(), instance_colour(k));
    }
    (PointCloud::new(points), colours)
}

/// Writes [`overlay`] as binary little-endian PLY with `red green blue` per point.
pub fn write_overlay<W: Write>(
    w: W,
    scene: &PointCloud,
    placed: &[(&PointCloud, Pose)],
) -> std::io::Result<()> {
    let (cloud, colours) = overlay(scene, placed);
    write::ply_coloured_cloud(w, &cloud, &colours, PlyEncoding::BinaryLittleEndian)
}

#[cfg(test)]
mod tests {
    use nalgebra::{Point3, Translation3, UnitQuaternion};

    use super::*;

    #[test]
    fn palette_is_distinct_saturated_and_never_grey() {
        let colours: Vec<[u8; 3]> = (0..64).map(instance_colour).collect();
        for (i, a) in colours.iter().enumerate() {
            assert_ne!(*a, SCENE_GREY);
            let spread = a.iter().max().unwrap() - a.iter().min().unwrap();
            assert!(spread > 150, "instance {i}: {a:?} is washed out");
            for b in &colours[..i] {
                assert_ne!(a, b, "instance {i} repeats a colour");
            }
        }
        // Neighbours in the list (what a user compares side by side) differ a lot.
        for w in colours.windows(2) {
            let d: i32 = w[0].iter().zip(&w[1]).map(|(&x, &y)| (x as i32 - y as i32).abs()).sum();
            assert!(d > 120, "{:?} vs {:?}", w[0], w[1]);
        }
    }

    #[test]
    fn instances_follow_the_scene_moved_by_their_poses() {
        let scene = PointCloud::new(vec![Point3::new(0.0, 0.0, 1.0); 3]);
        let model = PointCloud::new(vec![Point3::new(0.01, 0.0, 0.0), Point3::new(0.0, 0.02, 0.0)]);
        let poses = [
            Pose::identity(),
            Pose::from_parts(
                Translation3::new(0.1, 0.2, 0.7),
                UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0),
            ),
        ];
        let (cloud, colours) = overlay(&scene, &[(&model, poses[0]), (&model, poses[1])]);
        assert_eq!(cloud.len(), 3 + 2 * 2);
        assert_eq!(&colours[..3], &[SCENE_GREY; 3]);
        assert_eq!(&colours[3..5], &[instance_colour(0); 2]);
        assert_eq!(&colours[5..], &[instance_colour(1); 2]);
        let moved = poses[1] * model.points[0].cast::<f64>();
        assert!((cloud.points[5].cast::<f64>() - moved).norm() < 1e-6);
    }
}
