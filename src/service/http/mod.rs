//! HTTP adapter (axum): model upload and management, REST registration, the server's info,
//! health, metrics, the OpenAPI document and the web viewer.
//!
//! ```text
//! routes.rs    every route, its access and its body limit: the one table the router is built from
//! handlers.rs  the API's handlers
//! viewer.rs    the embedded viewer and the endpoints made for it
//! extract.rs   body / query / path extractors that fail with the service's JSON errors
//! openapi.rs   the OpenAPI document, with the security scheme and error answers of each route
//! ```
//!
//! Layers, outermost first: metrics (every request, by matched route and outcome), access
//! (the route's role from the table, checked before any body is read), then the route.
//! Unknown routes and methods answer with the same JSON error body as everything else.

pub mod extract;
pub mod handlers;
pub mod openapi;
pub mod routes;
pub mod viewer;

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::Router;
use axum::extract::{MatchedPath, Request, State};
use axum::http::{HeaderValue, header};
use axum::middleware::{Next, from_fn, from_fn_with_state};
use axum::response::{IntoResponse, Response};

use self::extract::{ApiError, BodyLimitOf, ErrorKind};
use self::routes::{Access, ROUTES};
use super::auth::{ApiKeys, Role};
use super::dispatcher::Dispatcher;
use super::error::ServiceError;
use super::metrics;

/// Size and time bounds of what a client sends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HttpLimits {
    /// Largest scene body, in bytes.
    pub max_request_bytes: usize,
    /// Largest model upload, in bytes.
    pub max_upload_bytes: usize,
    /// How long a client may take to send a body.
    pub read_timeout: Duration,
}

/// Shared state of the handlers.
#[derive(Clone)]
pub struct HttpState {
    pub dispatcher: Arc<Dispatcher>,
    pub limits: HttpLimits,
    /// API keys (empty: access control off).
    pub keys: Arc<ApiKeys>,
}

/// The router: every route of [`ROUTES`] with its body limit, then the access layer, then the
/// metrics layer around everything.
pub fn router(state: HttpState) -> Router {
    let mut app = Router::new();
    for route in ROUTES {
        let handler = (route.handler)().layer(axum::Extension(BodyLimitOf(route.body)));
        app = app.route(route.path, handler);
    }
    let keys = Arc::clone(&state.keys);
    app.fallback(unknown_route)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(from_fn_with_state(keys, authorize))
        .layer(from_fn(observe))
        .with_state(state)
}

/// The table's entry for a request, from its method and the router's matched path.
fn route_of(req: &Request) -> Option<&'static routes::Route> {
    let matched = req.extensions().get::<MatchedPath>()?;
    routes::find(req.method(), matched.as_str())
}

/// Access control, before any body is read: the route's role from the table; requests for no
/// route need a client key (so that without one, nobody learns which paths exist).
async fn authorize(State(keys): State<Arc<ApiKeys>>, req: Request, next: Next) -> Response {
    let needed = match route_of(&req).map(|r| r.access) {
        Some(Access::Open) => return next.run(req).await,
        Some(Access::Admin) => Role::Admin,
        Some(Access::Client) | None => Role::Client,
    };
    let presented = req.headers().get(header::AUTHORIZATION).map(HeaderValue::as_bytes);
    match keys.authorize(presented, needed) {
        Ok(_) => next.run(req).await,
        Err(e) => ApiError(e).into_response(),
    }
}

/// Request metrics of every answer, by route ("METHOD /path" of the table, or "unmatched")
/// and outcome (`ok` or the error kind).
async fn observe(req: Request, next: Next) -> Response {
    let t0 = Instant::now();
    let route = route_of(&req).map_or("unmatched".to_string(), |r| format!("{} {}", r.method, r.path));
    let resp = next.run(req).await;
    let code = match resp.extensions().get::<ErrorKind>() {
        Some(ErrorKind(kind)) => {
            metrics::error(kind);
            *kind
        }
        None if resp.status().is_success() => "ok",
        // Readiness while starting or draining: not an error of the request.
        None => "unavailable",
    };
    metrics::request(&route, code, t0.elapsed());
    resp
}

async fn unknown_route(req: Request) -> ApiError {
    ApiError(ServiceError::UnknownRoute(format!("{} {}", req.method(), req.uri().path())))
}

async fn method_not_allowed(req: Request) -> ApiError {
    ApiError(ServiceError::MethodNotAllowed(format!("{} {}", req.method(), req.uri().path())))
}
