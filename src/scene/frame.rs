//! The frame a client works in: the scene's units, where its camera sits in the robot's base
//! frame, and a region of interest in that frame. The pipeline works in the camera frame in
//! metres (its range image needs the camera at the origin), so the scene is converted on the
//! way in and the poses on the way out; the client never sees metres or the camera frame
//! unless it asked for them.

use nalgebra::{Point3, Translation3, UnitQuaternion};

use crate::cloud::{PointCloud, Units};
use crate::geometry::transform::{Pose, pose_from_row_major};

/// Why a frame option was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("camera_pose: {0}")]
    CameraPose(String),
    #[error("roi: {0}")]
    Roi(String),
}

/// An axis-aligned box in the output frame, in the scene's units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Roi {
    pub min: Point3<f64>,
    pub max: Point3<f64>,
}

impl Roi {
    /// `xmin, ymin, zmin, xmax, ymax, zmax`: finite, each minimum below its maximum.
    pub fn from_slice(v: &[f64]) -> Result<Self, FrameError> {
        if v.len() != 6 {
            return Err(FrameError::Roi(format!(
                "6 numbers (xmin,ymin,zmin,xmax,ymax,zmax), got {}",
                v.len()
            )));
        }
        if v.iter().any(|x| !x.is_finite()) {
            return Err(FrameError::Roi("every bound must be finite".into()));
        }
        let (min, max) = (Point3::new(v[0], v[1], v[2]), Point3::new(v[3], v[4], v[5]));
        if (0..3).any(|i| min[i] >= max[i]) {
            return Err(FrameError::Roi(format!("each minimum must be below its maximum, got {v:?}")));
        }
        Ok(Self { min, max })
    }

    pub fn contains(&self, p: &Point3<f64>) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }

    pub fn to_vec(&self) -> Vec<f64> {
        vec![self.min.x, self.min.y, self.min.z, self.max.x, self.max.y, self.max.z]
    }
}

/// Parses a camera -> base transform: 16 numbers, row-major, rigid (translation in the
/// scene's units).
pub fn camera_pose_from_slice(v: &[f64]) -> Result<Pose, FrameError> {
    pose_from_row_major(v).map_err(|e| FrameError::CameraPose(e.to_string()))
}

/// Where the scene's numbers live and where the poses go.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct OutputFrame {
    /// Units of the scene's coordinates, of `camera_pose`'s translation, of the ROI and of
    /// every returned translation and center.
    pub units: Units,
    /// Camera -> robot base: poses are returned in the base frame when set.
    pub camera_pose: Option<Pose>,
    /// Points outside are dropped before anything else.
    pub roi: Option<Roi>,
}

/// A scene converted for the pipeline.
#[derive(Debug, Clone, PartialEq)]
pub struct FramedScene {
    /// Camera frame, metres, inside the ROI.
    pub cloud: PointCloud,
    /// Points the ROI dropped.
    pub outside_roi: usize,
}

impl OutputFrame {
    /// `"base"` when a camera pose puts the answer in the robot's frame, else `"camera"`.
    pub fn name(&self) -> &'static str {
        if self.camera_pose.is_some() { "base" } else { "camera" }
    }

    /// A point in the client's frame and units.
    pub fn point_out(&self, camera_metres: &Point3<f64>) -> Point3<f64> {
        let p = Point3::from(camera_metres.coords / self.units.metres());
        match &self.camera_pose {
            Some(t) => t * p,
            None => p,
        }
    }

    /// A model -> camera pose in metres as the client wants it: model coordinates in the
    /// scene's units -> the output frame.
    pub fn pose_out(&self, camera_metres: &Pose) -> Pose {
        // The stages compose many small rotations, whose quaternion drifts off unit length by
        // ~1e-7: renormalised here so that what a client gets is a rotation to the last bit.
        let scaled = Pose::from_parts(
            Translation3::from(camera_metres.translation.vector / self.units.metres()),
            UnitQuaternion::new_normalize(camera_metres.rotation.into_inner()),
        );
        match &self.camera_pose {
            Some(t) => t * scaled,
            None => scaled,
        }
    }

    /// The scene as the pipeline needs it: the ROI applied in the output frame, then the kept
    /// points in metres in the camera frame (normals, when present, kept with their points).
    pub fn scene_in(&self, cloud: PointCloud) -> FramedScene {
        // The default request (metres, no ROI) keeps the decoded cloud as it is: no copy.
        if self.roi.is_none() && self.units == Units::M {
            return FramedScene { cloud, outside_roi: 0 };
        }
        let s = self.units.metres() as f32;
        let inside = |p: &Point3<f32>| {
            self.roi.is_none_or(|roi| {
                let q = p.cast::<f64>();
                roi.contains(&match &self.camera_pose {
                    Some(t) => t * q,
                    None => q,
                })
            })
        };
        let keep: Vec<bool> = cloud.points.iter().map(inside).collect();
        let outside_roi = keep.iter().filter(|k| !**k).count();
        let points =
            cloud.points.iter().zip(&keep).filter(|(_, k)| **k).map(|(p, _)| Point3::from(p.coords * s));
        let points: Vec<_> = points.collect();
        let normals =
            cloud.normals.map(|n| n.into_iter().zip(&keep).filter(|(_, k)| **k).map(|(n, _)| n).collect());
        FramedScene { cloud: PointCloud { points, normals }, outside_roi }
    }

    /// A camera-frame metre cloud in the client's frame and units (what the viewer draws
    /// under the returned poses).
    pub fn cloud_out(&self, camera_metres: &PointCloud) -> PointCloud {
        PointCloud::new(
            camera_metres.points.iter().map(|p| self.point_out(&p.cast::<f64>()).cast::<f32>()).collect(),
        )
    }

    /// A model-frame transform in metres (a symmetry) in the client's units.
    pub fn scale_transform(&self, t: &Pose) -> Pose {
        Pose::from_parts(Translation3::from(t.translation.vector / self.units.metres()), t.rotation)
    }

    /// The output frame's "up" for picking: the base's +z with a camera pose, toward the
    /// camera (-z of the camera frame) without one.
    pub fn up(&self) -> nalgebra::Vector3<f64> {
        if self.camera_pose.is_some() { nalgebra::Vector3::z() } else { -nalgebra::Vector3::z() }
    }

    /// How high a point of the output frame is for picking: along the base's +z with a
    /// camera pose, toward the camera (-z of the camera frame) without one.
    pub fn height(&self, out: &Point3<f64>) -> f64 {
        out.coords.dot(&self.up())
    }
}

/// Smaller than this many model diameters, a scene cannot hold the model: a units mistake.
const MIN_EXTENT_IN_DIAMETERS: f64 = 0.5;
/// Wider than this many, a part is a speck in it: most often a units mistake too.
const WARN_EXTENT_IN_DIAMETERS: f64 = 200.0;

/// What to tell the client about a scene whose size does not fit the model (after the ROI, in
/// metres): the scene's extent, the model's, and the units that would make them fit. Empty
/// when they fit.
pub fn scale_warnings(scene_metres: &PointCloud, diameter_m: f64, units: Units) -> Vec<String> {
    let extent = super::extent(&scene_metres.points);
    let ratio = extent / diameter_m.max(f64::MIN_POSITIVE);
    if (MIN_EXTENT_IN_DIAMETERS..=WARN_EXTENT_IN_DIAMETERS).contains(&ratio) || extent == 0.0 {
        return Vec::new();
    }
    // The unit under which the scene's numbers span about five model diameters.
    let raw = extent / units.metres();
    let off = |u: Units| (raw * u.metres() / (5.0 * diameter_m)).ln().abs();
    let likely = Units::ALL.into_iter().min_by(|a, b| off(*a).total_cmp(&off(*b))).unwrap_or_default();
    let hint = if likely == units {
        String::new()
    } else {
        format!("; in {likely} it would be {:.3} m (units={likely})", raw * likely.metres())
    };
    vec![format!(
        "the scene spans {extent:.4} m, {ratio:.2} times the model's diameter of {diameter_m:.4} m \
         (scene units: {units}){hint}"
    )]
}

/// The order of the returned instances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PickOrder {
    /// Most probably right first.
    #[default]
    Confidence,
    /// Highest first ([`OutputFrame::height`] of the center): the part on top, which a
    /// picker takes first.
    Height,
}

impl std::str::FromStr for PickOrder {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "" | "confidence" => Ok(PickOrder::Confidence),
            "height" => Ok(PickOrder::Height),
            other => Err(format!("sort '{other}': use confidence or height")),
        }
    }
}

impl PickOrder {
    pub fn name(self) -> &'static str {
        match self {
            PickOrder::Confidence => "confidence",
            PickOrder::Height => "height",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn cam() -> Pose {
        Pose::from_parts(
            Translation3::new(100.0, -50.0, 800.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        )
    }

    #[test]
    fn poses_and_points_go_to_the_clients_units_and_frame() {
        let frame = OutputFrame { units: Units::Mm, camera_pose: Some(cam()), roi: None };
        let pose_m = Pose::from_parts(
            Translation3::new(0.01, 0.02, 0.5),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
        );
        let out = frame.pose_out(&pose_m);
        // A model point given in mm lands where the metre pose puts it, in mm, in the base.
        let p_model_mm = Point3::new(5.0, -3.0, 2.0);
        let via_metres = frame.point_out(&(pose_m * Point3::from(p_model_mm.coords / 1000.0)));
        assert!((out * p_model_mm - via_metres).norm() < 1e-9);
        assert!(
            (frame.point_out(&Point3::new(0.0, 0.0, 0.5)) - Point3::new(100.0, -50.0, 300.0)).norm() < 1e-9
        );
        assert_eq!((frame.name(), OutputFrame::default().name()), ("base", "camera"));
    }

    #[test]
    fn the_roi_is_applied_in_the_output_frame_before_scaling() {
        let roi = Roi::from_slice(&[0.0, -100.0, 250.0, 200.0, 0.0, 350.0]).unwrap();
        let frame = OutputFrame { units: Units::Mm, camera_pose: Some(cam()), roi: Some(roi) };
        // Camera z 500 mm is base z 300 (inside); camera z 600 is base z 200 (outside).
        let cloud = PointCloud::new(vec![Point3::new(0.0, 0.0, 500.0), Point3::new(0.0, 0.0, 600.0)]);
        let framed = frame.scene_in(cloud);
        assert_eq!(framed.outside_roi, 1);
        assert_eq!(framed.cloud.points, vec![Point3::new(0.0, 0.0, 0.5)]);
    }

    #[test]
    fn a_scene_in_other_units_than_declared_is_warned_about() {
        // A 0.4 m bin of 5 cm parts sent in mm but declared m: 400 "metres" wide.
        let bin_mm = PointCloud::new(vec![Point3::new(0.0, 0.0, 500.0), Point3::new(400.0, 0.0, 500.0)]);
        let framed = OutputFrame::default().scene_in(bin_mm.clone());
        let w = scale_warnings(&framed.cloud, 0.05, Units::M);
        assert!(w.len() == 1 && w[0].contains("units=mm"), "{w:?}");
        let framed = OutputFrame { units: Units::Mm, ..Default::default() }.scene_in(bin_mm);
        assert!(scale_warnings(&framed.cloud, 0.05, Units::Mm).is_empty());
        // The other way: a metre scene declared mm is smaller than the part.
        let bin_m = PointCloud::new(vec![Point3::new(0.0, 0.0, 0.5), Point3::new(0.4, 0.0, 0.5)]);
        let framed = OutputFrame { units: Units::Mm, ..Default::default() }.scene_in(bin_m);
        let w = scale_warnings(&framed.cloud, 0.05, Units::Mm);
        assert!(w.len() == 1 && w[0].contains("units=m)"), "{w:?}");
    }

    #[test]
    fn bad_options_are_refused_with_what_is_wrong() {
        assert!(Roi::from_slice(&[0.0; 5]).unwrap_err().to_string().contains("6 numbers"));
        assert!(Roi::from_slice(&[0.0, 0.0, 0.0, 1.0, 1.0, 0.0]).unwrap_err().to_string().contains("below"));
        assert!(Roi::from_slice(&[0.0, 0.0, 0.0, 1.0, 1.0, f64::NAN]).is_err());
        let mut m = [0.0; 16];
        m[0] = 2.0;
        assert!(camera_pose_from_slice(&m).unwrap_err().to_string().starts_with("camera_pose"));
        assert_eq!("height".parse::<PickOrder>().unwrap(), PickOrder::Height);
        assert!("random".parse::<PickOrder>().is_err());
    }
}
