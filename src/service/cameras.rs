//! Named cameras: the calibration a cell controller would otherwise send with every request
//! (camera -> robot base pose, depth intrinsics and scale, region of interest, units), stored
//! once with `PUT /v1/cameras/{id}` and named with `camera=ID` on register.
//!
//! Records live in the model store (`DATA/cameras/<id>.json`, written atomically; a table of
//! the shared store) and are read there on every use: no cache to invalidate, so a
//! recalibration takes effect on the next request of every replica.

use std::sync::Arc;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::convert::DepthParts;
use super::error::ServiceError;
use super::registry::{store_err, validate_id_of};
use super::store::{ModelStore, now_rfc3339};
use crate::cloud::{Intrinsics, Units};
use crate::scene::frame::{Roi, camera_pose_from_slice};

/// Most cameras one server keeps (a cell has a handful; this bounds what a client can store).
pub const MAX_CAMERAS: usize = 1024;

/// What is stored for a camera (the body of `PUT /v1/cameras/{id}`). Every field is optional;
/// unknown fields are refused, so a misspelt one is not silently ignored.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// Camera -> robot base, 16 numbers row-major, translation in `units`: poses come back in
    /// the base frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<Vec<f64>>,
    /// Depth images: `fx, fy, cx, cy` in pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub intrinsics: Option<Vec<f64>>,
    /// Depth images: metres per count (absent: 0.001, millimetre counts).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_scale: Option<f64>,
    /// Region of interest in the output frame (base with `pose`), in `units`:
    /// `xmin, ymin, zmin, xmax, ymax, zmax`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub roi: Option<Vec<f64>>,
    /// Units of the camera's scans, of `pose`'s translation and of `roi`: `m` (the default),
    /// `cm`, `mm` or `in`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub units: Option<String>,
}

/// A stored camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Camera {
    pub id: String,
    /// RFC 3339 UTC, when it was last stored.
    pub updated: String,
    #[serde(flatten)]
    pub spec: CameraSpec,
}

/// Which stored camera a registration applied: its id and when it was stored, so that a
/// controller can log which calibration every pose came from.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct AppliedCamera {
    pub id: String,
    /// The record's `updated` (RFC 3339 UTC).
    pub updated: String,
}

/// The cameras of a store.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct CameraList {
    pub cameras: Vec<Camera>,
}

impl CameraSpec {
    /// Refuses a spec that a request could not use: every part is checked as a request's
    /// would be, so a stored camera never fails a registration later.
    pub fn validate(&self) -> Result<Units, ServiceError> {
        let invalid = |e: String| ServiceError::InvalidArgument(format!("camera: {e}"));
        let units = self.units()?;
        if let Some(p) = &self.pose {
            camera_pose_from_slice(p).map_err(|e| invalid(e.to_string()))?;
        }
        if let Some(k) = &self.intrinsics {
            Intrinsics::from_slice(k).map_err(|e| invalid(e.to_string()))?;
        }
        if let Some(s) = self.depth_scale
            && !(s.is_finite() && s > 0.0)
        {
            return Err(invalid(format!("depth_scale must be positive, got {s}")));
        }
        if let Some(r) = &self.roi {
            Roi::from_slice(r).map_err(|e| invalid(e.to_string()))?;
        }
        Ok(units)
    }

    fn units(&self) -> Result<Units, ServiceError> {
        self.units
            .as_deref()
            .unwrap_or("")
            .parse::<Units>()
            .map_err(|e| ServiceError::InvalidArgument(format!("camera: {e}")))
    }
}

/// What a request says about its camera (each part empty when absent), before a named
/// camera's record fills in what the request leaves out.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CameraParts {
    pub units: String,
    pub camera_pose: Vec<f64>,
    pub roi: Vec<f64>,
    pub depth: DepthParts,
}

impl CameraParts {
    /// The output frame these parts give.
    pub fn frame(&self) -> Result<crate::scene::frame::OutputFrame, ServiceError> {
        super::convert::frame_from_parts(&self.units, &self.camera_pose, &self.roi)
    }

    /// These parts completed by camera `id`'s record: its pose, ROI, intrinsics and depth scale
    /// where the request has none, its units when the request names none. A stored pose and
    /// ROI in other units than the request's are converted to them. A request that also sends
    /// a camera pose is refused: two calibrations, and no telling which one the robot trusts.
    pub fn with_camera(mut self, id: &str, camera: &CameraSpec) -> Result<Self, ServiceError> {
        if !self.camera_pose.is_empty() && camera.pose.is_some() {
            return Err(ServiceError::InvalidArgument(format!(
                "camera_pose and camera '{id}' both give the camera's pose: send one of them"
            )));
        }
        let stored = camera.validate()?;
        if self.units.is_empty() {
            self.units = stored.name().to_string();
        }
        let asked: Units = self.units.parse().map_err(|e| ServiceError::InvalidArgument(format!("{e}")))?;
        let factor = stored.metres() / asked.metres();
        if let Some(p) = &camera.pose {
            self.camera_pose = p.clone();
            for i in [3, 7, 11] {
                self.camera_pose[i] *= factor;
            }
        }
        if self.roi.is_empty()
            && let Some(r) = &camera.roi
        {
            self.roi = r.iter().map(|v| v * factor).collect();
        }
        if self.depth.intrinsics.is_empty()
            && let Some(k) = &camera.intrinsics
        {
            self.depth.intrinsics = k.clone();
        }
        if self.depth.depth_scale_m == 0.0
            && let Some(s) = camera.depth_scale
        {
            self.depth.depth_scale_m = s;
        }
        Ok(self)
    }
}

/// The cameras of one store. Calls block (files, the PostgreSQL client): run them on a
/// blocking thread.
pub struct Cameras {
    store: Arc<dyn ModelStore>,
}

impl Cameras {
    pub fn new(store: Arc<dyn ModelStore>) -> Self {
        Self { store }
    }

    /// Stores (replacing) camera `id`.
    pub fn put(&self, id: &str, spec: CameraSpec) -> Result<Camera, ServiceError> {
        validate_id_of("camera", id)?;
        spec.validate()?;
        if self.store.load_camera(id).map_err(store_err)?.is_none() {
            let n = self.store.list_cameras().map_err(store_err)?.len();
            if n >= MAX_CAMERAS {
                return Err(ServiceError::TooLarge {
                    what: "camera count".into(),
                    size: n as u64 + 1,
                    limit: MAX_CAMERAS as u64,
                });
            }
        }
        let camera = Camera { id: id.to_string(), updated: now_rfc3339(), spec };
        let record = serde_json::to_vec_pretty(&camera).expect("a camera serialises");
        self.store.put_camera(id, &record).map_err(store_err)?;
        Ok(camera)
    }

    pub fn get(&self, id: &str) -> Result<Camera, ServiceError> {
        validate_id_of("camera", id)?;
        let record = self
            .store
            .load_camera(id)
            .map_err(store_err)?
            .ok_or_else(|| ServiceError::NotFound { what: "camera", id: id.to_string() })?;
        parse(id, &record)
    }

    pub fn list(&self) -> Result<Vec<Camera>, ServiceError> {
        let records = self.store.list_cameras().map_err(store_err)?;
        // A record that does not parse (written by hand, say) is reported, not hidden.
        records.iter().map(|(id, r)| parse(id, r)).collect()
    }

    pub fn delete(&self, id: &str) -> Result<(), ServiceError> {
        validate_id_of("camera", id)?;
        if self.store.delete_camera(id).map_err(store_err)? {
            Ok(())
        } else {
            Err(ServiceError::NotFound { what: "camera", id: id.to_string() })
        }
    }
}

fn parse(id: &str, record: &[u8]) -> Result<Camera, ServiceError> {
    serde_json::from_slice(record)
        .map_err(|e| ServiceError::Internal(format!("stored camera '{id}' does not parse: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::store::FsStore;

    fn spec(json: &str) -> Result<CameraSpec, serde_json::Error> {
        serde_json::from_str(json)
    }

    #[test]
    fn specs_are_checked_as_requests_would_be() {
        let pose = "[1,0,0,400, 0,-1,0,-50, 0,0,-1,1200, 0,0,0,1]";
        let ok = spec(&format!(r#"{{"pose": {pose}, "roi": [0,0,0,1,1,1], "units": "mm"}}"#)).unwrap();
        assert_eq!(ok.validate().unwrap(), Units::Mm);
        for (json, why) in [
            (r#"{"pose": [1,0,0,0, 0,1,0,0, 0,0,2,0, 0,0,0,1]}"#, "rotation"),
            (r#"{"intrinsics": [600, -1, 320, 240]}"#, "intrinsics"),
            (r#"{"depth_scale": 0}"#, "depth_scale"),
            (r#"{"roi": [1,0,0,0,1,1]}"#, "roi"),
            (r#"{"units": "furlong"}"#, "units"),
        ] {
            let e = spec(json).unwrap().validate().unwrap_err();
            assert!(matches!(e, ServiceError::InvalidArgument(_)), "{json}: {e:?}");
            assert!(e.to_string().to_lowercase().contains(why) || why == "rotation", "{json}: {e}");
        }
        assert!(spec(r#"{"intrinsic": [1,1,1,1]}"#).is_err(), "a misspelt field is refused");
    }

    #[test]
    fn a_stored_camera_fills_in_what_the_request_leaves_out_in_its_units() {
        let camera = spec(
            r#"{"pose": [1,0,0,400, 0,1,0,-50, 0,0,1,1200, 0,0,0,1], "roi": [0,0,0,100,200,300],
                "intrinsics": [600,600,320,240], "depth_scale": 0.0001, "units": "mm"}"#,
        )
        .unwrap();
        let filled = CameraParts::default().with_camera("c", &camera).unwrap();
        assert_eq!(filled.units, "mm");
        assert_eq!((filled.camera_pose[3], filled.camera_pose[11]), (400.0, 1200.0));
        assert_eq!((filled.depth.intrinsics.len(), filled.depth.depth_scale_m), (4, 0.0001));
        // A request in metres gets the stored millimetres converted.
        let metres =
            CameraParts { units: "m".into(), ..Default::default() }.with_camera("c", &camera).unwrap();
        assert!((metres.camera_pose[3] - 0.4).abs() < 1e-12 && (metres.roi[4] - 0.2).abs() < 1e-12);
        // The request's own ROI wins; its own pose beside the stored one is refused.
        let own_roi = CameraParts { roi: vec![0.0, 0.0, 0.0, 1.0, 1.0, 1.0], ..Default::default() };
        assert_eq!(own_roi.with_camera("c", &camera).unwrap().roi[3], 1.0);
        let both = CameraParts { camera_pose: vec![0.0; 16], ..Default::default() };
        assert!(matches!(both.with_camera("c", &camera), Err(ServiceError::InvalidArgument(_))));
    }

    #[test]
    fn cameras_persist_replace_and_delete() {
        let tmp = tempfile::tempdir().unwrap();
        let cams = Cameras::new(Arc::new(FsStore::open(tmp.path()).unwrap()));
        assert!(matches!(cams.get("cell1"), Err(ServiceError::NotFound { what: "camera", .. })));
        cams.put("cell1", spec(r#"{"units": "mm"}"#).unwrap()).unwrap();
        cams.put("cell1", spec(r#"{"units": "cm"}"#).unwrap()).unwrap();
        cams.put("cell2", CameraSpec::default()).unwrap();
        assert!(matches!(cams.put("../x", CameraSpec::default()), Err(ServiceError::InvalidArgument(_))));
        // Another handle on the same directory (a restart) sees the same.
        let again = Cameras::new(Arc::new(FsStore::open(tmp.path()).unwrap()));
        let ids: Vec<String> = again.list().unwrap().into_iter().map(|c| c.id).collect();
        assert_eq!(ids, ["cell1", "cell2"]);
        assert_eq!(again.get("cell1").unwrap().spec.units.as_deref(), Some("cm"));
        again.delete("cell1").unwrap();
        assert!(matches!(cams.delete("cell1"), Err(ServiceError::NotFound { .. })));
        assert_eq!(cams.list().unwrap().len(), 1);
    }
}
