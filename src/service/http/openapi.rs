//! The OpenAPI document of the HTTP API, generated from the handlers and completed from the
//! route table: every route that needs a key carries the bearer security scheme and its 401
//! (and 403 for admin routes), every route with a body its 408 and 413, and every API route
//! the answers any request can get (429 when full, 503 starting or draining, 504 past its
//! deadline, 500), all with the JSON error body. Validated in CI (tests/service_interop.rs).

use axum::Json;
use utoipa::openapi::path::Operation;
use utoipa::openapi::security::{HttpAuthScheme, HttpBuilder, SecurityRequirement, SecurityScheme};
use utoipa::openapi::{ContentBuilder, HttpMethod, RefOr, ResponseBuilder};
use utoipa::{Modify, OpenApi};

use super::handlers::{self, RegisterAnswer, SceneJson};
use super::routes::{Access, BodyKind, ROUTES};
use super::viewer;
use crate::service::cameras::{AppliedCamera, Camera, CameraList, CameraSpec};
use crate::service::convert::{Deleted, ErrorBody, InstanceJson, ModelList, RegisterJson, ServedJson};
use crate::service::info::{NetworkInfo, ServerInfo};
use crate::service::registry::{ModelStatus, ModelView};

#[derive(OpenApi)]
#[openapi(
    info(title = "focusreg", description = "Multi-instance point cloud registration service"),
    paths(
        handlers::info,
        handlers::upload_model,
        handlers::list_models,
        handlers::get_model,
        handlers::delete_model,
        handlers::register,
        handlers::register_several,
        handlers::healthz,
        handlers::readyz,
        handlers::metrics_text,
        document,
        viewer::model_points,
        viewer::decode_scene,
        handlers::list_cameras,
        handlers::get_camera,
        handlers::put_camera,
        handlers::delete_camera
    ),
    components(schemas(
        ModelView,
        ModelStatus,
        ModelList,
        Deleted,
        RegisterAnswer,
        RegisterJson,
        SceneJson,
        InstanceJson,
        ServedJson,
        ErrorBody,
        ServerInfo,
        NetworkInfo,
        Camera,
        CameraSpec,
        CameraList,
        AppliedCamera
    )),
    modifiers(&Completed)
)]
pub struct ApiDoc;

/// The scheme's name in `components.securitySchemes`.
const BEARER: &str = "bearer";

/// Adds the security scheme and the answers every route can give (see the module comment).
struct Completed;

impl Modify for Completed {
    fn modify(&self, doc: &mut utoipa::openapi::OpenApi) {
        let components = doc.components.get_or_insert_with(Default::default);
        components.add_security_scheme(
            BEARER,
            SecurityScheme::Http(
                HttpBuilder::new()
                    .scheme(HttpAuthScheme::Bearer)
                    .description(Some("an API key (`role:key` of --api-keys-file), when keys are configured"))
                    .build(),
            ),
        );
        for route in ROUTES {
            let Some(item) = doc.paths.paths.get_mut(route.path) else { continue };
            let method = match route.method {
                "GET" => HttpMethod::Get,
                "PUT" => HttpMethod::Put,
                "POST" => HttpMethod::Post,
                "DELETE" => HttpMethod::Delete,
                _ => continue,
            };
            let op = match method {
                HttpMethod::Get => item.get.as_mut(),
                HttpMethod::Put => item.put.as_mut(),
                HttpMethod::Post => item.post.as_mut(),
                HttpMethod::Delete => item.delete.as_mut(),
                _ => None,
            };
            let Some(op) = op else { continue };
            if route.access == Access::Open {
                continue;
            }
            op.security = Some(vec![SecurityRequirement::new(BEARER, Vec::<String>::new())]);
            error(op, "401", "no API key, or an unknown one (`WWW-Authenticate: Bearer`)");
            if route.access == Access::Admin {
                error(op, "403", "a client key on an admin operation");
            }
            if route.body != BodyKind::None {
                error(op, "408", "the body did not arrive within the read timeout");
                error(op, "413", "over a size limit (body, scene points, model size, model count)");
            }
            error(op, "429", "too many requests in flight or queued (`Retry-After`)");
            error(op, "500", "a bug, or the disk");
            error(op, "503", "starting up, shutting down, or a network the method needs is not loaded");
            error(op, "504", "the request's deadline passed");
        }
    }
}

/// Adds an error answer with the JSON error body, unless the handler declared that status.
fn error(op: &mut Operation, status: &str, description: &str) {
    if op.responses.responses.contains_key(status) {
        return;
    }
    let body = ContentBuilder::new()
        .schema(Some(RefOr::Ref(utoipa::openapi::Ref::from_schema_name("ErrorBody"))))
        .build();
    let resp = ResponseBuilder::new().description(description).content("application/json", body).build();
    op.responses.responses.insert(status.to_string(), RefOr::T(resp));
}

/// This document (OpenAPI 3.1, JSON).
#[utoipa::path(get, path = "/openapi.json", responses((status = 200, description = "the OpenAPI document")))]
pub(super) async fn document() -> Json<utoipa::openapi::OpenApi> {
    Json(ApiDoc::openapi())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_route_but_the_viewer_files_is_documented_with_its_security() {
        let doc = ApiDoc::openapi();
        let json = serde_json::to_value(&doc).unwrap();
        assert!(json["components"]["securitySchemes"][BEARER]["scheme"] == "bearer", "{json}");
        for route in ROUTES.iter().filter(|r| !r.path.starts_with("/ui")) {
            let op = &json["paths"][route.path][route.method.to_lowercase()];
            assert!(op.is_object(), "{} {} is not in the document", route.method, route.path);
            let secured = op["security"].as_array().is_some_and(|s| !s.is_empty());
            assert_eq!(secured, route.access != Access::Open, "{route:?}");
            if route.access != Access::Open {
                for status in ["401", "429", "503", "504"] {
                    assert!(op["responses"][status].is_object(), "{route:?} lacks {status}");
                }
            }
            if route.body != BodyKind::None {
                assert!(op["responses"]["413"].is_object(), "{route:?} lacks 413");
            }
        }
    }
}
