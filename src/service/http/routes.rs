//! Every HTTP route in one table, with the access each needs. The router is built from this
//! table only and the access layer reads it, so a route cannot exist without a declared role
//! (a route added beside the table, after the access layer, was how two viewer routes once
//! answered without a key). README's route table is the same list; a test compares them.

use axum::http::Method;
use axum::routing::{MethodRouter, delete, get, post, put};

use super::{HttpState, handlers, viewer};

/// Who may call a route when API keys are configured.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    /// Probes, scrapers, the API description and the viewer's static files: no key.
    Open,
    /// A `client` or `admin` key.
    Client,
    /// An `admin` key.
    Admin,
}

impl Access {
    pub fn name(self) -> &'static str {
        match self {
            Access::Open => "open",
            Access::Client => "client",
            Access::Admin => "admin",
        }
    }
}

/// Which size limit a route's body has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BodyKind {
    None,
    /// A scene: `--max-request-bytes`.
    Scene,
    /// A model upload: `--max-upload-bytes`.
    Upload,
    /// A small JSON record (a camera): [`MAX_RECORD_BYTES`].
    Record,
}

/// Largest JSON record body (a camera is a few hundred bytes).
pub const MAX_RECORD_BYTES: usize = 64 << 10;

/// One route and its handler.
#[derive(Clone, Copy)]
pub struct Route {
    pub method: &'static str,
    /// axum's path syntax (`{id}`, `{*path}`), as in the OpenAPI document.
    pub path: &'static str,
    pub access: Access,
    pub body: BodyKind,
    pub(super) handler: fn() -> MethodRouter<HttpState>,
}

impl std::fmt::Debug for Route {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {} ({})", self.method, self.path, self.access.name())
    }
}

const fn r(
    method: &'static str,
    path: &'static str,
    access: Access,
    body: BodyKind,
    handler: fn() -> MethodRouter<HttpState>,
) -> Route {
    Route { method, path, access, body, handler }
}

/// The routes.
pub const ROUTES: &[Route] = &[
    r("GET", "/healthz", Access::Open, BodyKind::None, || get(handlers::healthz)),
    r("GET", "/readyz", Access::Open, BodyKind::None, || get(handlers::readyz)),
    r("GET", "/metrics", Access::Open, BodyKind::None, || get(handlers::metrics_text)),
    r("GET", "/openapi.json", Access::Open, BodyKind::None, || get(super::openapi::document)),
    r("GET", "/ui", Access::Open, BodyKind::None, || get(viewer::ui_index)),
    r("GET", "/ui/", Access::Open, BodyKind::None, || get(viewer::ui_index)),
    r("GET", "/ui/{*path}", Access::Open, BodyKind::None, || get(viewer::ui_file)),
    r("GET", "/v1/info", Access::Client, BodyKind::None, || get(handlers::info)),
    r("GET", "/v1/models", Access::Client, BodyKind::None, || get(handlers::list_models)),
    r("GET", "/v1/models/{id}", Access::Client, BodyKind::None, || get(handlers::get_model)),
    r("PUT", "/v1/models/{id}", Access::Admin, BodyKind::Upload, || put(handlers::upload_model)),
    r("DELETE", "/v1/models/{id}", Access::Admin, BodyKind::None, || delete(handlers::delete_model)),
    r("POST", "/v1/models/{id}/register", Access::Client, BodyKind::Scene, || post(handlers::register)),
    r("POST", "/v1/register", Access::Client, BodyKind::Scene, || post(handlers::register_several)),
    r("GET", "/v1/models/{id}/points", Access::Client, BodyKind::None, || get(viewer::model_points)),
    r("POST", "/v1/scenes/decode", Access::Client, BodyKind::Scene, || post(viewer::decode_scene)),
    r("GET", "/v1/cameras", Access::Client, BodyKind::None, || get(handlers::list_cameras)),
    r("GET", "/v1/cameras/{id}", Access::Client, BodyKind::None, || get(handlers::get_camera)),
    r("PUT", "/v1/cameras/{id}", Access::Admin, BodyKind::Record, || put(handlers::put_camera)),
    r("DELETE", "/v1/cameras/{id}", Access::Admin, BodyKind::None, || delete(handlers::delete_camera)),
];

/// The route of a request (its method and the router's matched path), if it is one.
pub fn find(method: &Method, matched_path: &str) -> Option<&'static Route> {
    ROUTES.iter().find(|r| r.method == method.as_str() && r.path == matched_path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_route_appears_once_with_the_access_its_kind_needs() {
        for (i, route) in ROUTES.iter().enumerate() {
            assert!(
                ROUTES[..i].iter().all(|o| (o.method, o.path) != (route.method, route.path)),
                "{} {} twice",
                route.method,
                route.path
            );
            // Everything under /v1 needs a key; nothing else does.
            assert_eq!(route.path.starts_with("/v1/"), route.access != Access::Open, "{route:?}");
            // Only uploads and deletes are admin operations.
            assert_eq!(route.access == Access::Admin, matches!(route.method, "PUT" | "DELETE"), "{route:?}");
        }
    }
}
