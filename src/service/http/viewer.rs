//! The web viewer: its page and scripts, embedded in the binary (served at `/ui`), and the
//! endpoints made for it: a ready model's sample points, and any supported scene file
//! converted to packed float32 xyz (so that a browser needs no PLY / PCD parser). The viewer
//! itself gets the scene back from its one registration call (`include=scene`).

use axum::extract::State;
use axum::http::{HeaderMap, HeaderName, StatusCode, header};
use axum::response::{IntoResponse, Response};

use super::HttpState;
use super::extract::{ApiError, Body, Path, Query};
use crate::cloud::NonFinite;
use crate::service::convert::{ErrorBody, non_finite_by_name, timeout_header};
use crate::service::scene_input::{SceneInput, pack_xyz_f32};

const JS: &str = "text/javascript; charset=utf-8";

/// `(path under /ui/, content type, bytes)`: the whole viewer. three.js is vendored from npm
/// at the version in `ui/vendor/three/VERSION` by `scripts/vendor-three.sh`.
const ASSETS: &[(&str, &str, &[u8])] = &[
    ("", "text/html; charset=utf-8", include_bytes!("../ui/index.html")),
    ("app.js", JS, include_bytes!("../ui/app.js")),
    ("style.css", "text/css; charset=utf-8", include_bytes!("../ui/style.css")),
    ("vendor/three/three.module.min.js", JS, include_bytes!("../ui/vendor/three/three.module.min.js")),
    ("vendor/three/three.core.min.js", JS, include_bytes!("../ui/vendor/three/three.core.min.js")),
    ("vendor/three/OrbitControls.js", JS, include_bytes!("../ui/vendor/three/OrbitControls.js")),
    ("vendor/three/LICENSE", "text/plain; charset=utf-8", include_bytes!("../ui/vendor/three/LICENSE")),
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

pub(super) async fn ui_index() -> Response {
    asset("")
}

pub(super) async fn ui_file(axum::extract::Path(path): axum::extract::Path<String>) -> Response {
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
              (status = 400, body = ErrorBody), (status = 404, body = ErrorBody), (status = 409, body = ErrorBody)))]
pub(super) async fn model_points(
    State(s): State<HttpState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    Ok(packed(&s.dispatcher.model_points(&id)?.samples.points))
}

/// Query of scene decoding.
#[derive(Debug, serde::Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
pub struct DecodeQuery {
    /// `drop` (the default) or `reject` points with a NaN / infinite coordinate.
    pub non_finite: Option<String>,
}

/// Decodes a scene file (PLY / PCD / XYZ, as `register` accepts it) into packed little-endian
/// float32 x, y, z, so that a browser can draw what it would send for registration.
#[utoipa::path(post, path = "/v1/scenes/decode", params(DecodeQuery),
    request_body(content = Vec<u8>, content_type = "application/octet-stream", description = "a PLY / PCD / XYZ file"),
    responses((status = 200, content_type = "application/octet-stream", body = Vec<u8>,
               description = "12 bytes a point; `x-point-count` header"),
              (status = 400, body = ErrorBody)))]
pub(super) async fn decode_scene(
    State(s): State<HttpState>,
    Query(q): Query<DecodeQuery>,
    headers: HeaderMap,
    Body(bytes): Body,
) -> Result<Response, ApiError> {
    let non_finite = q.non_finite.as_deref().map(non_finite_by_name).transpose()?.unwrap_or(NonFinite::Drop);
    let deadline = timeout_header(headers.get("x-request-timeout-ms").map(|v| v.as_bytes()))?;
    let decoded = s.dispatcher.decode_scene(SceneInput::File(bytes), non_finite, deadline).await?;
    Ok(packed(&decoded.cloud.points))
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
