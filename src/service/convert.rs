//! Every conversion between the protocols' types and the dispatcher's, in one place: protobuf
//! messages (gRPC), the JSON bodies and query values (HTTP). The adapters hold no mapping of
//! their own, so both protocols name, accept and refuse the same things.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use bytes::Bytes;
use serde::Serialize;
use utoipa::ToSchema;

use super::cameras::{AppliedCamera, Camera, CameraParts, CameraSpec};
use super::dispatcher::{RegisterCall, RegisterReply};
use super::error::ServiceError;
use super::info::{NetworkInfo, ServerInfo};
use super::proto;
use super::registry::{ModelStatus, ModelView};
use super::scene_input::SceneInput;
use crate::cloud::{DepthCamera, DepthEncoding, Format, Intrinsics, NonFinite, Units};
use crate::geometry::transform::pose_to_row_major;
use crate::pipeline::Method;
use crate::scene::frame::{OutputFrame, PickOrder, Roi, camera_pose_from_slice};

/// The options of a registration, whichever protocol carried them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CallOptions {
    pub max_instances: Option<usize>,
    pub min_confidence: Option<f64>,
    /// A product method ([`Method::PRODUCT`]); `auto` is the best measured one this server has.
    pub method: Method,
    /// Points with a NaN / infinite coordinate: dropped (and counted) or refused.
    pub non_finite: NonFinite,
    /// The scene's units, the camera's pose in the base frame, the region of interest.
    pub frame: OutputFrame,
    pub sort: PickOrder,
}

impl CallOptions {
    /// The registration call of `scene` against `model_ids` with these options (completed by
    /// `camera`'s record, when one was named).
    pub fn call(
        self,
        model_ids: Vec<String>,
        scene: SceneInput,
        deadline: Option<Instant>,
        camera: Option<AppliedCamera>,
    ) -> RegisterCall {
        RegisterCall { model_ids, scene, options: self, include_scene: false, deadline, camera }
    }
}

/// The models of a request as the protocols carry them: a first id (empty when absent)
/// and more.
pub fn model_ids(first: String, more: Vec<String>) -> Vec<String> {
    (!first.is_empty()).then_some(first).into_iter().chain(more).collect()
}

/// Model ids from a comma-separated list (HTTP `models=a,b`).
pub fn model_ids_by_name(text: &str) -> Vec<String> {
    text.split(',').map(str::trim).filter(|s| !s.is_empty()).map(str::to_string).collect()
}

/// A frame from its parts as both protocols carry them: units by name, a camera pose of 16
/// numbers and an ROI of 6 (each empty when absent).
pub fn frame_from_parts(units: &str, camera_pose: &[f64], roi: &[f64]) -> Result<OutputFrame, ServiceError> {
    let invalid = |e: String| ServiceError::InvalidArgument(e);
    Ok(OutputFrame {
        units: units_by_name(units)?,
        camera_pose: (!camera_pose.is_empty())
            .then(|| camera_pose_from_slice(camera_pose))
            .transpose()
            .map_err(|e| invalid(e.to_string()))?,
        roi: (!roi.is_empty())
            .then(|| Roi::from_slice(roi))
            .transpose()
            .map_err(|e| invalid(e.to_string()))?,
    })
}

// ---------------------------------------------------------------------------------------------
// Names shared by HTTP query values and the CLI
// ---------------------------------------------------------------------------------------------

/// `?method=`: a product method by name.
pub fn method_by_name(name: &str) -> Result<Method, ServiceError> {
    name.parse::<Method>().map_err(|e| ServiceError::InvalidArgument(e.to_string()))
}

/// `?non_finite=`: `drop` (the default) or `reject`.
pub fn non_finite_by_name(name: &str) -> Result<NonFinite, ServiceError> {
    match name {
        "drop" => Ok(NonFinite::Drop),
        "reject" => Ok(NonFinite::Reject),
        other => Err(ServiceError::InvalidArgument(format!("non_finite '{other}': use drop or reject"))),
    }
}

/// `?units=`: `m` (the default, also for an empty value), `cm`, `mm` or `in`.
pub fn units_by_name(name: &str) -> Result<Units, ServiceError> {
    name.parse::<Units>().map_err(|e| ServiceError::InvalidArgument(e.to_string()))
}

/// `?sort=`: `confidence` (the default) or `height`.
pub fn sort_by_name(name: &str) -> Result<PickOrder, ServiceError> {
    name.parse::<PickOrder>().map_err(ServiceError::InvalidArgument)
}

/// A list of numbers separated by commas (`?camera_pose=`, `?roi=`); empty for none.
pub fn numbers_by_name(what: &str, text: &str) -> Result<Vec<f64>, ServiceError> {
    if text.trim().is_empty() {
        return Ok(Vec::new());
    }
    text.split(',')
        .map(|v| v.trim().parse::<f64>())
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| ServiceError::InvalidArgument(format!("{what}: comma-separated numbers ({e})")))
}

/// `?format=` of an upload (an extension or format name); empty means detect.
pub fn format_by_name(name: &str) -> Result<Option<Format>, ServiceError> {
    if name.is_empty() {
        return Ok(None);
    }
    Format::from_extension(name).map(Some).ok_or_else(|| {
        ServiceError::InvalidArgument(format!("unknown format {name:?} (stl, obj, ply, pcd or xyz)"))
    })
}

/// How a depth image becomes points, as both protocols carry it: `fx, fy, cx, cy`, metres
/// per count (0: millimetre counts), and the size of a raw float image.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DepthParts {
    pub intrinsics: Vec<f64>,
    pub depth_scale_m: f64,
    pub width: u32,
    pub height: u32,
}

/// Millimetre counts: ROS `16UC1` and most 3D cameras' depth PNGs.
pub const DEFAULT_DEPTH_SCALE_M: f64 = 0.001;

/// A depth image scene (`png`: 16-bit PNG, else raw float32) whose points come out in `units`.
pub fn depth_scene(
    bytes: Bytes,
    png: bool,
    parts: &DepthParts,
    units: Units,
) -> Result<SceneInput, ServiceError> {
    let invalid = ServiceError::InvalidArgument;
    if parts.intrinsics.is_empty() {
        return Err(invalid(
            "a depth image needs the camera's intrinsics (HTTP intrinsics=fx,fy,cx,cy; gRPC RegisterOptions.depth)".into(),
        ));
    }
    let intrinsics = Intrinsics::from_slice(&parts.intrinsics).map_err(|e| invalid(e.to_string()))?;
    let scale_m = if parts.depth_scale_m == 0.0 { DEFAULT_DEPTH_SCALE_M } else { parts.depth_scale_m };
    if !(scale_m.is_finite() && scale_m > 0.0) {
        return Err(invalid(format!("depth_scale must be positive, got {scale_m}")));
    }
    let encoding = if png {
        DepthEncoding::Png16
    } else if parts.width == 0 || parts.height == 0 {
        return Err(invalid("a float32 depth image needs its width and height".into()));
    } else {
        DepthEncoding::F32 { width: parts.width, height: parts.height }
    };
    let camera = DepthCamera { intrinsics, depth_scale: scale_m / units.metres() };
    Ok(SceneInput::Depth { bytes, encoding, camera })
}

/// `?encoding=` of a scene: `file` (the default), `xyz-f32`, `depth-png` or `depth-f32` (these
/// two with `depth`).
pub fn scene_by_encoding(
    encoding: Option<&str>,
    bytes: Bytes,
    depth: &DepthParts,
    units: Units,
) -> Result<SceneInput, ServiceError> {
    match encoding {
        None | Some("file") => Ok(SceneInput::File(bytes)),
        Some("xyz-f32") => Ok(SceneInput::XyzF32(bytes)),
        Some("depth-png") => depth_scene(bytes, true, depth, units),
        Some("depth-f32") => depth_scene(bytes, false, depth, units),
        Some(e) => Err(ServiceError::InvalidArgument(format!(
            "unknown encoding {e:?} (file, xyz-f32, depth-png or depth-f32)"
        ))),
    }
}

/// HTTP's `x-request-timeout-ms` header: an absolute deadline from now.
pub fn timeout_header(value: Option<&[u8]>) -> Result<Option<Instant>, ServiceError> {
    let Some(v) = value else { return Ok(None) };
    std::str::from_utf8(v)
        .ok()
        .and_then(|s| s.trim().parse::<u64>().ok())
        .map(|ms| Some(Instant::now() + Duration::from_millis(ms)))
        .ok_or_else(|| ServiceError::InvalidArgument("x-request-timeout-ms must be an integer".into()))
}

// ---------------------------------------------------------------------------------------------
// gRPC
// ---------------------------------------------------------------------------------------------

pub fn method_from_proto(v: i32) -> Result<Method, ServiceError> {
    match proto::Method::try_from(v) {
        Ok(proto::Method::Unspecified | proto::Method::Auto) => Ok(Method::Auto),
        Ok(proto::Method::Geometric) => Ok(Method::Geometric),
        Ok(proto::Method::Cascade) => Ok(Method::Cascade),
        Err(_) => Err(ServiceError::InvalidArgument(format!(
            "unknown method {v} (METHOD_AUTO, METHOD_GEOMETRIC or METHOD_CASCADE; the research configurations are focusreg bench's)"
        ))),
    }
}

/// A method as the proto names it; the research configurations never reach a response (the
/// service does not run them), `None` for them all the same.
pub fn method_to_proto(m: Method) -> Option<proto::Method> {
    match m {
        Method::Auto => Some(proto::Method::Auto),
        Method::Geometric => Some(proto::Method::Geometric),
        Method::Cascade => Some(proto::Method::Cascade),
        Method::Learned
        | Method::LearnedMatching
        | Method::LearnedFull
        | Method::Masked
        | Method::LearnedMasked => None,
    }
}

pub fn non_finite_from_proto(v: i32) -> Result<NonFinite, ServiceError> {
    match proto::NonFinite::try_from(v) {
        Ok(proto::NonFinite::Unspecified | proto::NonFinite::Drop) => Ok(NonFinite::Drop),
        Ok(proto::NonFinite::Reject) => Ok(NonFinite::Reject),
        Err(_) => Err(ServiceError::InvalidArgument(format!("unknown non_finite {v}"))),
    }
}

/// The options of a request; its frame from `camera` (the request's camera parts, completed
/// by its named camera).
pub fn options_from_proto(
    o: Option<proto::RegisterOptions>,
    camera: &CameraParts,
) -> Result<CallOptions, ServiceError> {
    let o = o.unwrap_or_default();
    Ok(CallOptions {
        max_instances: (o.max_instances > 0).then_some(o.max_instances as usize),
        min_confidence: o.min_confidence,
        method: method_from_proto(o.method)?,
        non_finite: non_finite_from_proto(o.non_finite)?,
        frame: camera.frame()?,
        sort: sort_by_name(&o.sort)?,
    })
}

/// What `RegisterOptions` says about the camera (before a named camera completes it).
pub fn camera_parts_from_proto(o: Option<&proto::RegisterOptions>) -> CameraParts {
    let o = o.cloned().unwrap_or_default();
    let d = o.depth.unwrap_or_default();
    CameraParts {
        units: o.units,
        camera_pose: o.camera_pose,
        roi: o.roi,
        depth: DepthParts {
            intrinsics: d.intrinsics,
            depth_scale_m: d.depth_scale,
            width: d.width,
            height: d.height,
        },
    }
}

/// A camera as the API sends it.
pub fn camera_to_proto(c: &Camera) -> proto::Camera {
    let s = &c.spec;
    proto::Camera {
        id: c.id.clone(),
        pose: s.pose.clone().unwrap_or_default(),
        intrinsics: s.intrinsics.clone().unwrap_or_default(),
        depth_scale: s.depth_scale.unwrap_or(0.0),
        roi: s.roi.clone().unwrap_or_default(),
        units: s.units.clone().unwrap_or_default(),
        updated: c.updated.clone(),
    }
}

/// The id and spec of a camera sent to be stored (empty parts: none).
pub fn camera_from_proto(c: proto::Camera) -> (String, CameraSpec) {
    let some = |v: Vec<f64>| (!v.is_empty()).then_some(v);
    let spec = CameraSpec {
        pose: some(c.pose),
        intrinsics: some(c.intrinsics),
        depth_scale: (c.depth_scale != 0.0).then_some(c.depth_scale),
        roi: some(c.roi),
        units: (!c.units.is_empty()).then_some(c.units),
    };
    (c.id, spec)
}

/// The scene of a unary request; depth images are read with `depth` and the call's units.
pub fn scene_from_proto(
    scene: Option<proto::register_request::Scene>,
    depth: &DepthParts,
    call: &CallOptions,
) -> Result<SceneInput, ServiceError> {
    use proto::register_request::Scene;
    match scene {
        Some(Scene::XyzF32(b)) => Ok(SceneInput::XyzF32(b)),
        Some(Scene::File(b)) => Ok(SceneInput::File(b)),
        Some(Scene::DepthPng(b)) => depth_scene(b, true, depth, call.frame.units),
        Some(Scene::DepthF32(b)) => depth_scene(b, false, depth, call.frame.units),
        None => {
            Err(ServiceError::InvalidArgument("no scene: set xyz_f32, file, depth_png or depth_f32".into()))
        }
    }
}

pub fn streamed_scene(
    encoding: i32,
    data: Bytes,
    depth: &DepthParts,
    call: &CallOptions,
) -> Result<SceneInput, ServiceError> {
    match proto::SceneEncoding::try_from(encoding) {
        Ok(proto::SceneEncoding::Unspecified | proto::SceneEncoding::XyzF32) => Ok(SceneInput::XyzF32(data)),
        Ok(proto::SceneEncoding::File) => Ok(SceneInput::File(data)),
        Ok(proto::SceneEncoding::DepthPng) => depth_scene(data, true, depth, call.frame.units),
        Ok(proto::SceneEncoding::DepthF32) => depth_scene(data, false, depth, call.frame.units),
        Err(_) => Err(ServiceError::InvalidArgument(format!("unknown encoding {encoding}"))),
    }
}

pub fn register_response(r: &RegisterReply) -> proto::RegisterResponse {
    let t = &r.registration.timing;
    proto::RegisterResponse {
        instances: r
            .registration
            .instances
            .iter()
            .map(|i| {
                let q = i.pose.rotation;
                let tr = i.pose.translation.vector;
                proto::Instance {
                    pose: pose_to_row_major(&i.pose).to_vec(),
                    rotation: Some(proto::Quaternion { w: q.w, x: q.i, y: q.j, z: q.k }),
                    translation: Some(proto::Vec3 { x: tr.x, y: tr.y, z: tr.z }),
                    confidence: i.confidence,
                    center: Some(proto::Vec3 { x: i.center.x, y: i.center.y, z: i.center.z }),
                    inlier_ratio: i.inlier_ratio,
                    visibility: i.visibility,
                    occlusion: i.occlusion,
                    model_id: r.model_of(i).to_string(),
                }
            })
            .collect(),
        timing: Some(proto::Timing {
            queue_ms: t.queue,
            preprocess_ms: t.preprocess,
            focus_ms: t.focus,
            match_ms: t.matching,
            refine_ms: t.refine,
            total_ms: t.total,
        }),
        model_id: r.models.first().map(|m| m.0.clone()).unwrap_or_default(),
        model_version: r.models.first().map_or(0, |m| m.1),
        method: method_to_proto(r.method).unwrap_or(proto::Method::Unspecified) as i32,
        dropped_points: r.dropped_points as u64,
        outside_roi_points: r.outside_roi as u64,
        frame: r.frame.name().to_string(),
        units: r.frame.units.name().to_string(),
        warnings: r.warnings.clone(),
        models: r
            .models
            .iter()
            .map(|(id, version)| proto::ServedModel { id: id.clone(), version: *version })
            .collect(),
        camera: r
            .camera
            .as_ref()
            .map(|c| proto::AppliedCamera { id: c.id.clone(), updated: c.updated.clone() }),
    }
}

pub fn model_status(s: ModelStatus) -> proto::ModelStatus {
    match s {
        ModelStatus::Pending => proto::ModelStatus::Pending,
        ModelStatus::Ready => proto::ModelStatus::Ready,
        ModelStatus::Failed => proto::ModelStatus::Failed,
    }
}

pub fn model_info(v: &ModelView) -> proto::ModelInfo {
    proto::ModelInfo {
        id: v.id.clone(),
        version: v.version,
        status: model_status(v.status) as i32,
        error: v.error.clone().unwrap_or_default(),
        diameter_m: v.diameter_m.unwrap_or(0.0),
        voxel_size_m: v.voxel_size_m.unwrap_or(0.0),
        num_vertices: v.num_vertices,
        num_faces: v.num_faces,
        num_samples: v.num_samples.unwrap_or(0),
        feature_version: v.feature_version,
        created: v.created.clone(),
        pending_version: v.pending_version,
        source_format: v.source_format.clone(),
        units: v.units.name().to_string(),
        symmetries: v.symmetries.iter().map(|m| proto::Transform { matrix: m.clone() }).collect(),
    }
}

pub fn server_info(i: &ServerInfo) -> proto::ServerInfo {
    let method = |m: Method| method_to_proto(m).unwrap_or(proto::Method::Unspecified) as i32;
    proto::ServerInfo {
        version: i.version.clone(),
        networks: i
            .networks
            .iter()
            .map(|n: &NetworkInfo| proto::NetworkInfo {
                name: n.name.clone(),
                loaded: n.loaded,
                id: n.id.clone().unwrap_or_default(),
                dir: n.dir.clone(),
                error: n.error.clone().unwrap_or_default(),
            })
            .collect(),
        auto_method: method(i.auto_method),
        methods: i.methods.iter().map(|m| method(*m)).collect(),
        onnx_runtime: i.onnx_runtime.clone(),
    }
}

// ---------------------------------------------------------------------------------------------
// HTTP bodies
// ---------------------------------------------------------------------------------------------

/// Every HTTP error body: `{"error": "...", "kind": "invalid_argument"}`.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorBody {
    pub error: String,
    /// One of the kinds of README's error table.
    pub kind: String,
}

impl From<&ServiceError> for ErrorBody {
    fn from(e: &ServiceError) -> Self {
        Self { error: e.to_string(), kind: e.kind().to_string() }
    }
}

/// One instance in a registration result.
#[derive(Debug, Serialize, ToSchema)]
pub struct InstanceJson {
    /// Model -> scene, row-major 4x4.
    pub pose: Vec<f64>,
    pub confidence: f64,
    pub center: [f64; 3],
    pub inlier_ratio: f64,
    /// Share of the whole model surface the scan supports (what of the part is seen).
    pub visibility: f64,
    /// Share of its camera-facing surface that other returned instances cover.
    pub occlusion: f64,
    /// The model it is an instance of (one of the request's).
    pub model_id: String,
}

/// A model of a registration and the version that served.
#[derive(Debug, Serialize, ToSchema)]
pub struct ServedJson {
    pub id: String,
    pub version: u64,
}

/// A registration result: the CLI's JSON plus the model, the method that ran and what was
/// dropped from the scene.
#[derive(Debug, Serialize, ToSchema)]
pub struct RegisterJson {
    pub instances: Vec<InstanceJson>,
    /// Milliseconds per stage: queue, preprocess, focus, match, refine, total. With several
    /// models the stage times add up over them (they run concurrently; `total` is wall time).
    pub timing_ms: BTreeMap<String, f64>,
    /// The first model and the version that served; all of them in `models`.
    pub model_id: String,
    pub model_version: u64,
    /// Every model of the request, in its order.
    pub models: Vec<ServedJson>,
    /// The named camera applied (`camera=ID`): its id and when it was stored.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub camera: Option<AppliedCamera>,
    /// What ran (what `auto` resolved to).
    pub method: String,
    /// Scene points dropped for a NaN / infinite coordinate (`non_finite=drop`).
    pub dropped_points: usize,
    /// Scene points outside the `roi`.
    pub outside_roi_points: usize,
    /// The frame of the poses: `camera`, or `base` when a `camera_pose` was given.
    pub frame: String,
    /// Units of the returned translations and centers (the scene's).
    pub units: String,
    /// What the client should know about its input (e.g. a scene whose size does not fit
    /// the model's: most often a units mistake).
    pub warnings: Vec<String>,
}

impl From<&RegisterReply> for RegisterJson {
    fn from(r: &RegisterReply) -> Self {
        Self {
            instances: r
                .registration
                .instances
                .iter()
                .map(|i| InstanceJson {
                    pose: pose_to_row_major(&i.pose).to_vec(),
                    confidence: i.confidence,
                    center: [i.center.x, i.center.y, i.center.z],
                    inlier_ratio: i.inlier_ratio,
                    visibility: i.visibility,
                    occlusion: i.occlusion,
                    model_id: r.model_of(i).to_string(),
                })
                .collect(),
            timing_ms: r.registration.timing.as_map(),
            model_id: r.models.first().map(|m| m.0.clone()).unwrap_or_default(),
            model_version: r.models.first().map_or(0, |m| m.1),
            models: r
                .models
                .iter()
                .map(|(id, version)| ServedJson { id: id.clone(), version: *version })
                .collect(),
            camera: r.camera.clone(),
            method: r.method.name().to_string(),
            dropped_points: r.dropped_points,
            outside_roi_points: r.outside_roi,
            frame: r.frame.name().to_string(),
            units: r.frame.units.name().to_string(),
            warnings: r.warnings.clone(),
        }
    }
}

#[derive(Debug, Serialize, ToSchema)]
pub struct ModelList {
    pub models: Vec<ModelView>,
}

#[derive(Debug, Serialize, ToSchema)]
pub struct Deleted {
    pub deleted: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn methods_round_trip_through_the_proto_and_reserved_numbers_are_refused() {
        for m in Method::PRODUCT {
            let p = method_to_proto(m).expect("a product method has a proto value");
            assert_eq!(method_from_proto(p as i32).unwrap(), m);
        }
        assert_eq!(method_from_proto(0).unwrap(), Method::Auto);
        for removed in [2, 4, 5, 6, 7, 77] {
            assert!(method_from_proto(removed).is_err(), "{removed}");
        }
        for m in Method::ALL.into_iter().filter(|m| !m.is_product()) {
            assert_eq!(method_to_proto(m), None);
        }
    }

    #[test]
    fn query_values_and_headers() {
        assert_eq!(non_finite_by_name("drop").unwrap(), NonFinite::Drop);
        assert_eq!(non_finite_by_name("reject").unwrap(), NonFinite::Reject);
        assert!(non_finite_by_name("keep").is_err());
        assert_eq!(non_finite_from_proto(0).unwrap(), NonFinite::Drop);
        assert!(format_by_name("").unwrap().is_none());
        assert!(format_by_name("docx").is_err());
        let none = DepthParts::default();
        let m = Units::M;
        assert!(matches!(
            scene_by_encoding(Some("xyz-f32"), Bytes::new(), &none, m),
            Ok(SceneInput::XyzF32(_))
        ));
        assert!(scene_by_encoding(Some("png"), Bytes::new(), &none, m).is_err());
        // Depth images need intrinsics, raw ones a size; millimetre counts by default.
        let e = scene_by_encoding(Some("depth-png"), Bytes::new(), &none, m).unwrap_err();
        assert!(e.to_string().contains("intrinsics"), "{e}");
        let k = DepthParts { intrinsics: vec![500.0, 500.0, 320.0, 240.0], ..Default::default() };
        assert!(
            scene_by_encoding(Some("depth-f32"), Bytes::new(), &k, m)
                .unwrap_err()
                .to_string()
                .contains("width")
        );
        match scene_by_encoding(Some("depth-png"), Bytes::new(), &k, Units::Mm).unwrap() {
            SceneInput::Depth { camera, encoding: DepthEncoding::Png16, .. } => {
                assert!((camera.depth_scale - 1.0).abs() < 1e-12, "mm counts in mm: {}", camera.depth_scale)
            }
            other => panic!("{other:?}"),
        }
        let negative = DepthParts { depth_scale_m: -1.0, ..k };
        assert!(scene_by_encoding(Some("depth-png"), Bytes::new(), &negative, m).is_err());
        assert!(timeout_header(Some(b" 250 ")).unwrap().is_some());
        assert!(timeout_header(Some(b"-1")).is_err());
        assert!(method_by_name("cascade").is_ok() && method_by_name("neural").is_err());
        assert_eq!(units_by_name("").unwrap(), Units::M);
        assert!(units_by_name("feet").is_err());
        assert_eq!(numbers_by_name("roi", "1, 2,3").unwrap(), vec![1.0, 2.0, 3.0]);
        assert!(numbers_by_name("roi", "1,x").unwrap_err().to_string().starts_with("roi"));
        assert!(numbers_by_name("roi", "").unwrap().is_empty());
        assert!(sort_by_name("height").is_ok() && sort_by_name("size").is_err());
    }

    #[test]
    fn frames_are_built_from_both_protocols_parts_and_bad_ones_refused() {
        let mut identity = [0.0; 16];
        for i in 0..4 {
            identity[5 * i] = 1.0;
        }
        let f = frame_from_parts("mm", &identity, &[0.0, 0.0, 0.0, 1.0, 1.0, 1.0]).unwrap();
        assert_eq!((f.units, f.name(), f.roi.is_some()), (Units::Mm, "base", true));
        assert_eq!(frame_from_parts("", &[], &[]).unwrap(), OutputFrame::default());
        for (u, c, r) in
            [("yd", &[][..], &[][..]), ("", &[1.0; 3][..], &[][..]), ("", &[][..], &[1.0; 6][..])]
        {
            assert!(
                matches!(frame_from_parts(u, c, r), Err(ServiceError::InvalidArgument(_))),
                "{u} {c:?} {r:?}"
            );
        }
    }
}
