//! The handlers of the HTTP API: each decodes its request, calls the dispatcher, encodes the
//! answer (see [`crate::service::convert`] for every conversion).

use axum::Json;
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::IntoResponse;
use base64::Engine;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::HttpState;
use super::extract::{ApiError, Body, Path, Query};
use crate::cloud::NonFinite;
use crate::pipeline::Method;
use crate::service::cameras::{Camera, CameraList, CameraParts, CameraSpec};
use crate::service::convert::{
    CallOptions, Deleted, DepthParts, ErrorBody, ModelList, RegisterJson, format_by_name, method_by_name,
    model_ids_by_name, non_finite_by_name, numbers_by_name, scene_by_encoding, sort_by_name, timeout_header,
    units_by_name,
};
use crate::service::dispatcher::{Health, RegisterCall};
use crate::service::error::ServiceError;
use crate::service::info::ServerInfo;
use crate::service::metrics;
use crate::service::registry::ModelView;
use crate::service::scene_input::pack_xyz_f32;

/// Query of a model upload.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct UploadQuery {
    /// `stl`, `obj`, `ply`, `pcd` or `xyz`; detected from the content when absent.
    pub format: Option<String>,
    /// Units of the file's coordinates: `m` (the default), `cm`, `mm` (what most CAD tools
    /// export) or `in`. A part spanning less than 1 mm or more than 5 m in them is refused.
    pub units: Option<String>,
}

/// Query of a registration.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct RegisterQuery {
    /// `file` (PLY / PCD / XYZ, detected; the default), `xyz-f32` (packed little-endian
    /// float32 x, y, z), `depth-png` (a 16-bit grey PNG of depth counts) or `depth-f32` (raw
    /// little-endian float32 depths, with `width` and `height`); depth images need
    /// `intrinsics`.
    pub encoding: Option<String>,
    /// Depth images: the camera's `fx,fy,cx,cy` in pixels.
    pub intrinsics: Option<String>,
    /// Depth images: metres per count (default 0.001, millimetre counts).
    pub depth_scale: Option<f64>,
    /// `depth-f32`: the image's size in pixels.
    pub width: Option<u32>,
    pub height: Option<u32>,
    /// Most instances returned (at least 1; default 64).
    pub max_instances: Option<usize>,
    /// Instances below this confidence are dropped (0..1, default 0.6).
    pub min_confidence: Option<f64>,
    /// `auto` (the default), `geometric` or `cascade` (503 without the focusing network).
    pub method: Option<String>,
    /// Points with a NaN / infinite coordinate: `drop` (the default; counted in
    /// `dropped_points`) or `reject` (400).
    pub non_finite: Option<String>,
    /// `scene`: the answer also carries the decoded scene (`scene`), what the viewer draws,
    /// so it sends each scene once.
    pub include: Option<String>,
    /// Units of the scene's coordinates, of `camera_pose`'s translation and of the `roi`:
    /// `m` (the default), `cm`, `mm` or `in`. Returned translations and centers are in the
    /// same units.
    pub units: Option<String>,
    /// Camera -> robot base, 16 comma-separated numbers, row-major (translation in `units`):
    /// poses and centers are then returned in the base frame (`frame: "base"`).
    pub camera_pose: Option<String>,
    /// Region of interest in the output frame, in `units`: `xmin,ymin,zmin,xmax,ymax,zmax`.
    /// Points outside are dropped before anything else.
    pub roi: Option<String>,
    /// `confidence` (the default) or `height`: highest first, along the base's +z with a
    /// `camera_pose`, toward the camera without one.
    pub sort: Option<String>,
    /// A named camera (`PUT /v1/cameras/{id}`): its pose, ROI, intrinsics, depth scale and
    /// units apply where this request gives none (with `camera_pose` as well: 400).
    pub camera: Option<String>,
}

/// The decoded scene of a registration asked for with `include=scene`.
#[derive(Debug, Serialize, ToSchema)]
pub struct SceneJson {
    pub points: usize,
    /// Packed little-endian float32 x, y, z, base64 (standard alphabet, padded).
    pub xyz_f32_base64: String,
}

/// A registration answer: the result, and the decoded scene when asked for.
#[derive(Debug, Serialize, ToSchema)]
pub struct RegisterAnswer {
    #[serde(flatten)]
    pub result: RegisterJson,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene: Option<SceneJson>,
}

/// What this server runs: version, loaded networks, what `auto` resolves to.
#[utoipa::path(get, path = "/v1/info", responses((status = 200, body = ServerInfo)))]
pub async fn info(State(s): State<HttpState>) -> Json<ServerInfo> {
    Json(s.dispatcher.info().clone())
}

/// Upload a CAD model (new version of `id`); features are prepared in the background.
#[utoipa::path(put, path = "/v1/models/{id}", params(("id" = String, Path), UploadQuery),
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "STL / OBJ / PLY mesh or a point cloud"),
    responses((status = 202, body = ModelView), (status = 400, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub async fn upload_model(
    State(s): State<HttpState>,
    Path(id): Path<String>,
    Query(q): Query<UploadQuery>,
    headers: HeaderMap,
    Body(bytes): Body,
) -> Result<(StatusCode, Json<ModelView>), ApiError> {
    let format = format_by_name(q.format.as_deref().unwrap_or(""))?;
    let units = units_by_name(q.units.as_deref().unwrap_or(""))?;
    let deadline = timeout_header(headers.get("x-request-timeout-ms").map(|v| v.as_bytes()))?;
    let view = s.dispatcher.upload_model(id, bytes, format, units, deadline).await?;
    Ok((StatusCode::ACCEPTED, Json(view)))
}

/// List the models of the registry.
#[utoipa::path(get, path = "/v1/models", responses((status = 200, body = ModelList)))]
pub async fn list_models(State(s): State<HttpState>) -> Json<ModelList> {
    Json(ModelList { models: s.dispatcher.list_models() })
}

/// One model: status (pending / ready / failed), sizes, versions.
#[utoipa::path(get, path = "/v1/models/{id}", params(("id" = String, Path)),
    responses((status = 200, body = ModelView), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn get_model(
    State(s): State<HttpState>,
    Path(id): Path<String>,
) -> Result<Json<ModelView>, ApiError> {
    Ok(Json(s.dispatcher.get_model(&id)?))
}

/// Delete a model (requests already running finish with it).
#[utoipa::path(delete, path = "/v1/models/{id}", params(("id" = String, Path)),
    responses((status = 200, body = Deleted), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn delete_model(
    State(s): State<HttpState>,
    Path(id): Path<String>,
) -> Result<Json<Deleted>, ApiError> {
    s.dispatcher.delete_model(id).await?;
    Ok(Json(Deleted { deleted: true }))
}

/// Register a scene: the pose of every instance of model `id`. The deadline comes from the
/// `x-request-timeout-ms` header (default: the server's).
#[utoipa::path(post, path = "/v1/models/{id}/register", params(("id" = String, Path), RegisterQuery,
        ("x-request-timeout-ms" = Option<u64>, Header, description = "deadline in milliseconds")),
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "the scene: a PLY / PCD / XYZ file, or packed float32 xyz with encoding=xyz-f32"),
    responses((status = 200, body = RegisterAnswer), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody),
               (status = 409, body = ErrorBody)))]
pub async fn register(
    State(s): State<HttpState>,
    Path(id): Path<String>,
    Query(q): Query<RegisterQuery>,
    headers: HeaderMap,
    Body(bytes): Body,
) -> Result<Json<RegisterAnswer>, ApiError> {
    register_models(&s, vec![id], &q, &headers, bytes).await
}

/// Query of a registration against several models.
#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct ModelsQuery {
    /// The models to find in the scene, comma-separated (at most 8): the scene is prepared
    /// once, each model focused and matched, and a surface claimed by one model's instance
    /// cannot support another's. Each instance names its `model_id`.
    pub models: Option<String>,
}

/// Register a scene against several models at once (kitting, mixed bins); every option of
/// `/v1/models/{id}/register` applies.
#[utoipa::path(post, path = "/v1/register", params(ModelsQuery, RegisterQuery,
        ("x-request-timeout-ms" = Option<u64>, Header, description = "deadline in milliseconds")),
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "the scene, as for /v1/models/{id}/register"),
    responses((status = 200, body = RegisterAnswer), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody),
               (status = 409, body = ErrorBody)))]
pub async fn register_several(
    State(s): State<HttpState>,
    Query(m): Query<ModelsQuery>,
    Query(q): Query<RegisterQuery>,
    headers: HeaderMap,
    Body(bytes): Body,
) -> Result<Json<RegisterAnswer>, ApiError> {
    let ids = model_ids_by_name(m.models.as_deref().unwrap_or(""));
    register_models(&s, ids, &q, &headers, bytes).await
}

/// The registration of both routes.
async fn register_models(
    s: &HttpState,
    model_ids: Vec<String>,
    q: &RegisterQuery,
    headers: &HeaderMap,
    bytes: bytes::Bytes,
) -> Result<Json<RegisterAnswer>, ApiError> {
    let include_scene = match q.include.as_deref() {
        None | Some("") => false,
        Some("scene") => true,
        Some(other) => {
            return Err(
                ServiceError::InvalidArgument(format!("include '{other}': the only value is scene")).into()
            );
        }
    };
    let text = |v: &Option<String>| v.clone().unwrap_or_default();
    let camera = CameraParts {
        units: text(&q.units),
        camera_pose: numbers_by_name("camera_pose", &text(&q.camera_pose))?,
        roi: numbers_by_name("roi", &text(&q.roi))?,
        depth: DepthParts {
            intrinsics: numbers_by_name("intrinsics", &text(&q.intrinsics))?,
            depth_scale_m: q.depth_scale.unwrap_or(0.0),
            width: q.width.unwrap_or(0),
            height: q.height.unwrap_or(0),
        },
    };
    let (camera, applied) = s.dispatcher.with_camera(&text(&q.camera), camera).await?;
    let options = CallOptions {
        max_instances: q.max_instances,
        min_confidence: q.min_confidence,
        method: q.method.as_deref().map(method_by_name).transpose()?.unwrap_or(Method::Auto),
        // Depth cameras and PCL mark missing pixels with NaN: dropping them is the default.
        non_finite: q.non_finite.as_deref().map(non_finite_by_name).transpose()?.unwrap_or(NonFinite::Drop),
        frame: camera.frame()?,
        sort: sort_by_name(&text(&q.sort))?,
    };
    let call = RegisterCall {
        model_ids,
        scene: scene_by_encoding(q.encoding.as_deref(), bytes, &camera.depth, options.frame.units)?,
        options,
        include_scene,
        deadline: timeout_header(headers.get("x-request-timeout-ms").map(|v| v.as_bytes()))?,
        camera: applied,
    };
    let reply = s.dispatcher.register(call).await?;
    let scene = reply.scene.as_ref().map(|c| SceneJson {
        points: c.len(),
        xyz_f32_base64: base64::engine::general_purpose::STANDARD.encode(pack_xyz_f32(&c.points)),
    });
    Ok(Json(RegisterAnswer { result: RegisterJson::from(&reply), scene }))
}

/// The named cameras.
#[utoipa::path(get, path = "/v1/cameras", responses((status = 200, body = CameraList)))]
pub async fn list_cameras(State(s): State<HttpState>) -> Result<Json<CameraList>, ApiError> {
    Ok(Json(CameraList { cameras: s.dispatcher.list_cameras().await? }))
}

/// One named camera.
#[utoipa::path(get, path = "/v1/cameras/{id}", params(("id" = String, Path)),
    responses((status = 200, body = Camera), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn get_camera(
    State(s): State<HttpState>,
    Path(id): Path<String>,
) -> Result<Json<Camera>, ApiError> {
    Ok(Json(s.dispatcher.get_camera(id).await?))
}

/// Store (or replace) a named camera: its calibration, which `camera=ID` on register applies.
#[utoipa::path(put, path = "/v1/cameras/{id}", params(("id" = String, Path)),
    request_body(content = CameraSpec, content_type = "application/json"),
    responses((status = 200, body = Camera), (status = 400, body = ErrorBody), (status = 413, body = ErrorBody)))]
pub async fn put_camera(
    State(s): State<HttpState>,
    Path(id): Path<String>,
    Body(bytes): Body,
) -> Result<Json<Camera>, ApiError> {
    let spec: CameraSpec = serde_json::from_slice(&bytes)
        .map_err(|e| ServiceError::InvalidArgument(format!("camera: not a camera record ({e})")))?;
    Ok(Json(s.dispatcher.put_camera(id, spec).await?))
}

/// Delete a named camera.
#[utoipa::path(delete, path = "/v1/cameras/{id}", params(("id" = String, Path)),
    responses((status = 200, body = Deleted), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody)))]
pub async fn delete_camera(
    State(s): State<HttpState>,
    Path(id): Path<String>,
) -> Result<Json<Deleted>, ApiError> {
    s.dispatcher.delete_camera(id).await?;
    Ok(Json(Deleted { deleted: true }))
}

/// Liveness: the process answers.
#[utoipa::path(get, path = "/healthz", responses((status = 200, description = "alive")))]
pub async fn healthz() -> &'static str {
    "ok"
}

/// Readiness: the registry is loaded, the workers are warm and the server is not draining.
#[utoipa::path(get, path = "/readyz", responses((status = 200, description = "ready"), (status = 503, description = "not ready")))]
pub async fn readyz(State(s): State<HttpState>) -> (StatusCode, &'static str) {
    match s.dispatcher.health() {
        Health::Serving => (StatusCode::OK, "ready"),
        Health::Starting => (StatusCode::SERVICE_UNAVAILABLE, "starting"),
        Health::Draining => (StatusCode::SERVICE_UNAVAILABLE, "draining"),
    }
}

/// Prometheus metrics (text format 0.0.4, every family with HELP and TYPE).
#[utoipa::path(get, path = "/metrics", responses((status = 200, description = "Prometheus text format")))]
pub async fn metrics_text() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")], metrics::render())
}
