//! HTTP adapter (axum): model upload and management, REST registration, health, metrics and
//! the OpenAPI document generated from these handlers.

use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, Method, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post, put};
use axum::{Json, Router};
use bytes::Bytes;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, OpenApi, ToSchema};

use super::auth::{ApiKeys, Role};
use super::dispatcher::{Dispatcher, Health, RegisterCall, RegisterReply};
use super::error::ServiceError;
use super::metrics;
use super::registry::ModelView;
use super::scene_input::SceneInput;
use crate::cloud::Format;
use crate::geometry::transform::pose_to_row_major;
use crate::pipeline::Method as StageMethod;

/// Shared state of the handlers.
#[derive(Clone)]
pub struct HttpState {
    pub dispatcher: Arc<Dispatcher>,
    /// Largest scene body of a registration, in bytes.
    pub max_request_bytes: usize,
    /// API keys of the `/v1` routes (empty: access control off).
    pub keys: Arc<ApiKeys>,
}

/// An error body: `{"error": "...", "kind": "invalid_argument"}`.
#[derive(Debug, Serialize, ToSchema)]
pub struct ErrorBody {
    pub error: String,
    pub kind: String,
}

/// A failed request as an HTTP response: the mapped status, the JSON body and, for overload,
/// `Retry-After`.
pub struct ApiError(pub ServiceError);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let e = self.0;
        let mut resp =
            (e.http_status(), Json(ErrorBody { error: e.to_string(), kind: e.kind().to_string() }))
                .into_response();
        if let Some(after) = e.retry_after()
            && let Ok(v) = HeaderValue::from_str(&after.as_secs().max(1).to_string())
        {
            resp.headers_mut().insert(header::RETRY_AFTER, v);
        }
        if matches!(e, ServiceError::Unauthenticated(_)) {
            resp.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        resp
    }
}

impl From<ServiceError> for ApiError {
    fn from(e: ServiceError) -> Self {
        ApiError(e)
    }
}

/// A body the size limit rejected becomes our 413; other body errors are 400.
pub(super) fn body(
    r: Result<Bytes, BytesRejection>,
    what: &str,
    limit: usize,
) -> Result<Bytes, ServiceError> {
    r.map_err(|rej| {
        if rej.status() == StatusCode::PAYLOAD_TOO_LARGE {
            ServiceError::TooLarge { what: what.to_string(), size: limit as u64 + 1, limit: limit as u64 }
        } else {
            ServiceError::InvalidArgument(format!("reading the body: {rej}"))
        }
    })
}

pub(super) fn observe<T>(
    route: &'static str,
    t0: Instant,
    r: Result<T, ServiceError>,
) -> Result<T, ApiError> {
    let code = match &r {
        Ok(_) => "ok",
        Err(e) => {
            metrics::error(e.kind());
            e.kind()
        }
    };
    metrics::request(route, code, t0.elapsed());
    r.map_err(ApiError)
}

/// Query of a model upload.
#[derive(Debug, Deserialize, IntoParams)]
pub struct UploadQuery {
    /// `stl`, `obj`, `ply`, `pcd` or `xyz`; detected from the content when absent.
    pub format: Option<String>,
}

/// Query of a registration.
#[derive(Debug, Deserialize, IntoParams)]
pub struct RegisterQuery {
    /// `file` (PLY / PCD / XYZ, detected; the default) or `xyz-f32` (packed little-endian
    /// float32 x, y, z).
    pub encoding: Option<String>,
    /// Most instances returned.
    pub max_instances: Option<usize>,
    /// Instances below this confidence are dropped (0..1).
    pub min_confidence: Option<f64>,
    /// `geometric`, `learned`, `learned-matching`, `learned-full`, `masked`, `learned-masked`,
    /// `cascade` (503 without the network each needs) or `auto` (the default).
    pub method: Option<String>,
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

/// A registration result: the CLI's JSON plus the model id and version used.
#[derive(Debug, Serialize, ToSchema)]
pub struct RegisterJson {
    pub instances: Vec<InstanceJson>,
    /// Milliseconds per stage: queue, preprocess, focus, match, refine, total.
    pub timing_ms: BTreeMap<String, f64>,
    pub model_id: String,
    pub model_version: u64,
}

impl From<RegisterReply> for RegisterJson {
    fn from(r: RegisterReply) -> Self {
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
            model_id: r.model_id,
            model_version: r.model_version,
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

/// Upload a CAD model (new version of `id`); features are prepared in the background.
#[utoipa::path(put, path = "/v1/models/{id}", params(("id" = String, Path), UploadQuery),
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "STL / OBJ / PLY mesh or a point cloud"),
    responses((status = 202, body = ModelView), (status = 400, body = ErrorBody), (status = 409, body = ErrorBody),
               (status = 413, body = ErrorBody), (status = 503, body = ErrorBody)))]
async fn upload_model(
    State(s): State<HttpState>,
    Path(id): Path<String>,
    Query(q): Query<UploadQuery>,
    bytes: Result<Bytes, BytesRejection>,
) -> Result<(StatusCode, Json<ModelView>), ApiError> {
    let t0 = Instant::now();
    let limit = s.dispatcher.registry().limits().max_upload_bytes;
    let r = async {
        let bytes = body(bytes, "model upload", limit)?;
        let format = match q.format.as_deref() {
            None | Some("") => None,
            Some(f) => Some(
                Format::from_extension(f)
                    .ok_or_else(|| ServiceError::InvalidArgument(format!("unknown format {f:?}")))?,
            ),
        };
        s.dispatcher.upload_model(id, bytes, format).await
    }
    .await;
    observe("PUT /v1/models/{id}", t0, r).map(|v| (StatusCode::ACCEPTED, Json(v)))
}

/// List the models of the registry.
#[utoipa::path(get, path = "/v1/models", responses((status = 200, body = ModelList)))]
async fn list_models(State(s): State<HttpState>) -> Result<Json<ModelList>, ApiError> {
    let t0 = Instant::now();
    observe("GET /v1/models", t0, Ok(ModelList { models: s.dispatcher.list_models() })).map(Json)
}

/// One model: status (pending / ready / failed), sizes, versions.
#[utoipa::path(get, path = "/v1/models/{id}", params(("id" = String, Path)),
    responses((status = 200, body = ModelView), (status = 404, body = ErrorBody)))]
async fn get_model(State(s): State<HttpState>, Path(id): Path<String>) -> Result<Json<ModelView>, ApiError> {
    let t0 = Instant::now();
    observe("GET /v1/models/{id}", t0, s.dispatcher.get_model(&id)).map(Json)
}

/// Delete a model (requests already running finish with it).
#[utoipa::path(delete, path = "/v1/models/{id}", params(("id" = String, Path)),
    responses((status = 200, body = Deleted), (status = 404, body = ErrorBody)))]
async fn delete_model(State(s): State<HttpState>, Path(id): Path<String>) -> Result<Json<Deleted>, ApiError> {
    let t0 = Instant::now();
    observe(
        "DELETE /v1/models/{id}",
        t0,
        s.dispatcher.delete_model(id).await.map(|_| Deleted { deleted: true }),
    )
    .map(Json)
}

/// Register a scene: the pose of every instance of model `id`. The deadline comes from the
/// `x-request-timeout-ms` header (default: the server's).
#[utoipa::path(post, path = "/v1/models/{id}/register", params(("id" = String, Path), RegisterQuery,
        ("x-request-timeout-ms" = Option<u64>, Header, description = "deadline in milliseconds")),
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "the scene: a PLY / PCD / XYZ file, or packed float32 xyz with encoding=xyz-f32"),
    responses((status = 200, body = RegisterJson), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody),
               (status = 409, body = ErrorBody), (status = 413, body = ErrorBody), (status = 429, body = ErrorBody),
               (status = 503, body = ErrorBody), (status = 504, body = ErrorBody)))]
async fn register(
    State(s): State<HttpState>,
    Path(id): Path<String>,
    Query(q): Query<RegisterQuery>,
    headers: HeaderMap,
    bytes: Result<Bytes, BytesRejection>,
) -> Result<Json<RegisterJson>, ApiError> {
    let t0 = Instant::now();
    let r = async {
        let bytes = body(bytes, "scene", s.max_request_bytes)?;
        let scene = match q.encoding.as_deref() {
            None | Some("file") => SceneInput::File(bytes),
            Some("xyz-f32") => SceneInput::XyzF32(bytes),
            Some(e) => {
                return Err(ServiceError::InvalidArgument(format!(
                    "unknown encoding {e:?} (file or xyz-f32)"
                )));
            }
        };
        let deadline = match headers.get("x-request-timeout-ms") {
            None => None,
            Some(v) => Some(
                v.to_str()
                    .ok()
                    .and_then(|s| s.trim().parse::<u64>().ok())
                    .map(|ms| Instant::now() + Duration::from_millis(ms))
                    .ok_or_else(|| {
                        ServiceError::InvalidArgument("x-request-timeout-ms must be an integer".into())
                    })?,
            ),
        };
        let method = match q.method.as_deref() {
            None | Some("auto") => None,
            Some(name) => Some(StageMethod::from_name(name).ok_or_else(|| {
                let names: Vec<&str> = StageMethod::ALL.iter().map(|m| m.name()).collect();
                ServiceError::InvalidArgument(format!("method '{name}': use {} or auto", names.join(", ")))
            })?),
        };
        let call = RegisterCall {
            model_id: id,
            scene,
            max_instances: q.max_instances,
            min_confidence: q.min_confidence,
            method,
            deadline,
        };
        s.dispatcher.register(call).await.map(RegisterJson::from)
    }
    .await;
    observe("POST /v1/models/{id}/register", t0, r).map(Json)
}

/// Liveness: the process answers.
#[utoipa::path(get, path = "/healthz", responses((status = 200, description = "alive")))]
async fn healthz() -> &'static str {
    "ok"
}

/// Readiness: the registry is loaded, the workers are warm and the server is not draining.
#[utoipa::path(get, path = "/readyz", responses((status = 200, description = "ready"), (status = 503, description = "not ready")))]
async fn readyz(State(s): State<HttpState>) -> (StatusCode, &'static str) {
    match s.dispatcher.health() {
        Health::Serving => (StatusCode::OK, "ready"),
        Health::Starting => (StatusCode::SERVICE_UNAVAILABLE, "starting"),
        Health::Draining => (StatusCode::SERVICE_UNAVAILABLE, "draining"),
    }
}

/// Prometheus metrics (text format).
#[utoipa::path(get, path = "/metrics", responses((status = 200, description = "Prometheus text format")))]
async fn metrics_text() -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], metrics::render())
}

#[derive(OpenApi)]
#[openapi(
    info(title = "focusreg", description = "Multi-instance point cloud registration service"),
    paths(upload_model, list_models, get_model, delete_model, register, healthz, readyz, metrics_text),
    components(schemas(ModelView, ModelList, Deleted, RegisterJson, InstanceJson, ErrorBody))
)]
pub struct ApiDoc;

async fn openapi() -> Json<utoipa::openapi::OpenApi> {
    let mut doc = ApiDoc::openapi();
    doc.merge(super::viewer::ViewerDoc::openapi());
    Json(doc)
}

/// Access control of the `/v1` routes, before any body is read: uploads and deletes need the
/// admin role, everything else the client role.
async fn authorize(
    State(keys): State<Arc<ApiKeys>>,
    req: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    let t0 = Instant::now();
    let (needed, route) = match (req.method().clone(), req.uri().path()) {
        (Method::PUT, _) => (Role::Admin, "PUT /v1/models/{id}"),
        (Method::DELETE, _) => (Role::Admin, "DELETE /v1/models/{id}"),
        (Method::POST, _) => (Role::Client, "POST /v1/models/{id}/register"),
        (_, "/v1/models") => (Role::Client, "GET /v1/models"),
        _ => (Role::Client, "GET /v1/models/{id}"),
    };
    let presented = req.headers().get(header::AUTHORIZATION).map(HeaderValue::as_bytes);
    match keys.authorize(presented, needed) {
        Ok(_) => next.run(req).await,
        Err(e) => observe::<()>(route, t0, Err(e)).expect_err("an error").into_response(),
    }
}

/// The router. Scene bodies are bounded by `state.max_request_bytes`, uploads by the
/// registry's upload limit.
pub fn router(state: HttpState) -> Router {
    let upload_limit = state.dispatcher.registry().limits().max_upload_bytes;
    let max_request_bytes = state.max_request_bytes;
    let keys = Arc::clone(&state.keys);
    Router::new()
        .route("/v1/models", get(list_models))
        .route(
            "/v1/models/{id}",
            put(upload_model).layer(DefaultBodyLimit::max(upload_limit)).get(get_model).delete(delete_model),
        )
        .route("/v1/models/{id}/register", post(register).layer(DefaultBodyLimit::max(max_request_bytes)))
        // Health, metrics and the API description stay open (probes and scrapers carry no key).
        .route_layer(axum::middleware::from_fn_with_state(keys, authorize))
        .route("/healthz", get(healthz))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics_text))
        .route("/openapi.json", get(openapi))
        .merge(super::viewer::routes(max_request_bytes))
        .with_state(state)
}
