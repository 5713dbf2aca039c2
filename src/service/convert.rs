//! Every conversion between the protocols' types and the dispatcher's, in one place: protobuf
//! messages (gRPC), the JSON bodies and query values (HTTP). The adapters hold no mapping of
//! their own, so both protocols name, accept and refuse the same things.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use bytes::Bytes;
use serde::Serialize;
use utoipa::ToSchema;

use super::dispatcher::{RegisterCall, RegisterReply};
use super::error::ServiceError;
use super::info::{NetworkInfo, ServerInfo};
use super::proto;
use super::registry::{ModelStatus, ModelView};
use super::scene_input::SceneInput;
use crate::cloud::{Format, NonFinite};
use crate::geometry::transform::pose_to_row_major;
use crate::pipeline::Method;

/// The options of a registration, whichever protocol carried them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CallOptions {
    pub max_instances: Option<usize>,
    pub min_confidence: Option<f64>,
    pub method: Method,
    pub non_finite: NonFinite,
}

impl CallOptions {
    /// The registration call of `scene` against `model_id` with these options.
    pub fn call(self, model_id: String, scene: SceneInput, deadline: Option<Instant>) -> RegisterCall {
        RegisterCall {
            model_id,
            scene,
            max_instances: self.max_instances,
            min_confidence: self.min_confidence,
            method: self.method,
            non_finite: self.non_finite,
            include_scene: false,
            deadline,
        }
    }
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

/// `?format=` of an upload (an extension or format name); empty means detect.
pub fn format_by_name(name: &str) -> Result<Option<Format>, ServiceError> {
    if name.is_empty() {
        return Ok(None);
    }
    Format::from_extension(name).map(Some).ok_or_else(|| {
        ServiceError::InvalidArgument(format!("unknown format {name:?} (stl, obj, ply, pcd or xyz)"))
    })
}

/// `?encoding=` of a scene: `file` (the default) or `xyz-f32`.
pub fn scene_by_encoding(encoding: Option<&str>, bytes: Bytes) -> Result<SceneInput, ServiceError> {
    match encoding {
        None | Some("file") => Ok(SceneInput::File(bytes)),
        Some("xyz-f32") => Ok(SceneInput::XyzF32(bytes)),
        Some(e) => Err(ServiceError::InvalidArgument(format!("unknown encoding {e:?} (file or xyz-f32)"))),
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

pub fn options_from_proto(o: Option<proto::RegisterOptions>) -> Result<CallOptions, ServiceError> {
    let o = o.unwrap_or_default();
    Ok(CallOptions {
        max_instances: (o.max_instances > 0).then_some(o.max_instances as usize),
        min_confidence: o.min_confidence,
        method: method_from_proto(o.method)?,
        non_finite: non_finite_from_proto(o.non_finite)?,
    })
}

pub fn scene_from_proto(scene: Option<proto::register_request::Scene>) -> Result<SceneInput, ServiceError> {
    match scene {
        Some(proto::register_request::Scene::XyzF32(b)) => Ok(SceneInput::XyzF32(b)),
        Some(proto::register_request::Scene::File(b)) => Ok(SceneInput::File(b)),
        None => Err(ServiceError::InvalidArgument("no scene: set xyz_f32 or file".into())),
    }
}

pub fn streamed_scene(encoding: i32, data: Bytes) -> Result<SceneInput, ServiceError> {
    match proto::SceneEncoding::try_from(encoding) {
        Ok(proto::SceneEncoding::Unspecified | proto::SceneEncoding::XyzF32) => Ok(SceneInput::XyzF32(data)),
        Ok(proto::SceneEncoding::File) => Ok(SceneInput::File(data)),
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
        model_id: r.model_id.clone(),
        model_version: r.model_version,
        method: method_to_proto(r.method).unwrap_or(proto::Method::Unspecified) as i32,
        dropped_points: r.dropped_points as u64,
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
}

/// A registration result: the CLI's JSON plus the model, the method that ran and what was
/// dropped from the scene.
#[derive(Debug, Serialize, ToSchema)]
pub struct RegisterJson {
    pub instances: Vec<InstanceJson>,
    /// Milliseconds per stage: queue, preprocess, focus, match, refine, total.
    pub timing_ms: BTreeMap<String, f64>,
    pub model_id: String,
    pub model_version: u64,
    /// What ran (what `auto` resolved to).
    pub method: String,
    /// Scene points dropped for a NaN / infinite coordinate (`non_finite=drop`).
    pub dropped_points: usize,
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
                })
                .collect(),
            timing_ms: r.registration.timing.as_map(),
            model_id: r.model_id.clone(),
            model_version: r.model_version,
            method: r.method.name().to_string(),
            dropped_points: r.dropped_points,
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
        assert!(matches!(scene_by_encoding(Some("xyz-f32"), Bytes::new()), Ok(SceneInput::XyzF32(_))));
        assert!(scene_by_encoding(Some("png"), Bytes::new()).is_err());
        assert!(timeout_header(Some(b" 250 ")).unwrap().is_some());
        assert!(timeout_header(Some(b"-1")).is_err());
        assert!(method_by_name("cascade").is_ok() && method_by_name("neural").is_err());
    }
}
