//! The web viewer: its page and scripts, embedded in the binary (served at `/ui`), and the two
//! endpoints it draws from: a ready model's sample points, and any supported scene file
//! converted to packed float32 xyz (so that the browser needs no PLY / PCD parser).

use std::time::Instant;

use axum::Router;
use axum::extract::rejection::BytesRejection;
use axum::extract::{DefaultBodyLimit, Path, State};
use axum::http::{HeaderName, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use bytes::Bytes;
use utoipa::OpenApi;

use super::error::ServiceError;
use super::http::{ApiError, HttpState, body, observe};
use super::scene_input::{SceneInput, pack_xyz_f32};

const JS: &str = "text/javascript; charset=utf-8";

/// `(path under /ui/, content type, bytes)`: the whole viewer. three.js is vendored from npm
/// at the version in `ui/vendor/three/VERSION` by `scripts/vendor-three.sh`.
const ASSETS: &[(&str, &str, &[u8])] = &[
    ("", "text/html; charset=utf-8", include_bytes!("ui/index.html")),
    ("app.js", JS, include_bytes!("ui/app.js")),
    ("style.css", "text/css; charset=utf-8", include_bytes!("ui/style.css")),
    ("vendor/three/three.module.min.js", JS, include_bytes!("ui/vendor/three/three.module.min.js")),
    ("vendor/three/three.core.min.js", JS, include_bytes!("ui/vendor/three/three.core.min.js")),
    ("vendor/three/OrbitControls.js", JS, include_bytes!("ui/vendor/three/OrbitControls.js")),
    ("vendor/three/LICENSE", "text/plain; charset=utf-8", include_bytes!("ui/vendor/three/LICENSE")),
];

/// The number of points in a packed xyz answer.
const POINT_COUNT: HeaderName = HeaderName::from_static("x-point-count");

fn asset(path: &str) -> Response {
    match ASSETS.iter().find(|(p, _, _)| *p == path) {
        Some((_, ty, bytes)) => {
            ([(header::CONTENT_TYPE, *ty), (header::CACHE_CONTROL, "no-cache")], *bytes).into_response()
        }
        None => (StatusCode::NOT_FOUND, "no such file in the viewer").into_response(),
    }
}

async fn ui_index() -> Response {
    asset("")
}

async fn ui_file(Path(path): Path<String>) -> Response {
    asset(&path)
}

fn packed(points: &[nalgebra::Point3<f32>]) -> Response {
    let n = points.len().to_string();
    ([(header::CONTENT_TYPE, "application/octet-stream".to_string()), (POINT_COUNT, n)], pack_xyz_f32(points))
        .into_response()
}

/// The served model's surface samples (model frame, metres) as packed little-endian float32
/// x, y, z: the points the viewer draws at each returned pose.
#[utoipa::path(get, path = "/v1/models/{id}/points", params(("id" = String, Path)),
    responses((status = 200, content_type = "application/octet-stream", body = Vec<u8>,
               description = "12 bytes a point; `x-point-count` header"),
              (status = 404, body = super::http::ErrorBody), (status = 409, body = super::http::ErrorBody)))]
pub(super) async fn model_points(
    State(s): State<HttpState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    let t0 = Instant::now();
    let r = s.dispatcher.registry().get_ready(&id).map(|served| packed(&served.model.samples.points));
    observe("GET /v1/models/{id}/points", t0, r)
}

/// Decodes a scene file (PLY / PCD / XYZ, as `register` accepts it) into packed little-endian
/// float32 x, y, z, so that a browser can draw what it sent for registration.
#[utoipa::path(post, path = "/v1/scenes/decode",
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "a PLY / PCD / XYZ file"),
    responses((status = 200, content_type = "application/octet-stream", body = Vec<u8>,
               description = "12 bytes a point; `x-point-count` header"),
              (status = 400, body = super::http::ErrorBody), (status = 413, body = super::http::ErrorBody)))]
pub(super) async fn decode_scene(
    State(s): State<HttpState>,
    bytes: Result<Bytes, BytesRejection>,
) -> Result<Response, ApiError> {
    let t0 = Instant::now();
    let max_points = s.dispatcher.max_scene_points();
    let r = async {
        let input = SceneInput::File(body(bytes, "scene", s.max_request_bytes)?);
        tokio::task::spawn_blocking(move || input.decode(max_points))
            .await
            .map_err(|e| ServiceError::Internal(format!("decode task: {e}")))?
            .map(|cloud| packed(&cloud.points))
    }
    .await;
    observe("POST /v1/scenes/decode", t0, r)
}

/// The OpenAPI paths of the viewer's endpoints, merged into the service's document.
#[derive(OpenApi)]
#[openapi(paths(model_points, decode_scene))]
pub struct ViewerDoc;

/// The viewer's routes, merged into the HTTP router.
pub(super) fn routes(max_request_bytes: usize) -> Router<HttpState> {
    Router::new()
        .route("/ui", get(ui_index))
        .route("/ui/", get(ui_index))
        .route("/ui/{*path}", get(ui_file))
        .route("/v1/models/{id}/points", get(model_points))
        .route("/v1/scenes/decode", post(decode_scene).layer(DefaultBodyLimit::max(max_request_bytes)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_asset_the_page_names_is_served() {
        let page = std::str::from_utf8(ASSETS[0].2).unwrap();
        let app = std::str::from_utf8(ASSETS[1].2).unwrap();
        for name in ["/ui/app.js", "/ui/style.css", "/ui/vendor/three/three.module.min.js"] {
            assert!(page.contains(name), "index.html does not load {name}");
        }
        assert!(app.contains("vendor/three/OrbitControls.js"));
        // three's module build imports its core by this relative name.
        let module = std::str::from_utf8(ASSETS[3].2).unwrap();
        assert!(module.contains("\"./three.core.min.js\""));
        for (p, _, _) in ASSETS {
            assert_eq!(asset(p).status(), StatusCode::OK, "{p}");
        }
        assert_eq!(asset("../Cargo.toml").status(), StatusCode::NOT_FOUND);
    }
}
