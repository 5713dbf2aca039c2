//! The extractors of the handlers, each failing with the service's own error (the JSON body,
//! the mapped status) instead of axum's plain-text rejections: the request body (bounded in
//! size and in time), query strings and path parameters.

use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::request::Parts;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use bytes::Bytes;
use http_body_util::{BodyExt, LengthLimitError, Limited};
use serde::de::DeserializeOwned;

use super::HttpState;
use super::routes::BodyKind;
use crate::service::convert::ErrorBody;
use crate::service::error::ServiceError;

/// A failed request as an HTTP response: the mapped status, the JSON body, `Retry-After` for
/// overload, `WWW-Authenticate` for a missing key, and the kind in a response extension for
/// the metrics layer.
pub struct ApiError(pub ServiceError);

/// The error kind of a response, for the metrics layer.
#[derive(Debug, Clone, Copy)]
pub struct ErrorKind(pub &'static str);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let e = self.0;
        let mut resp = (e.http_status(), axum::Json(ErrorBody::from(&e))).into_response();
        if let Some(after) = e.retry_after()
            && let Ok(v) = HeaderValue::from_str(&after.as_secs().max(1).to_string())
        {
            resp.headers_mut().insert(header::RETRY_AFTER, v);
        }
        if matches!(e, ServiceError::Unauthenticated(_)) {
            resp.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer"));
        }
        resp.extensions_mut().insert(ErrorKind(e.kind()));
        resp
    }
}

impl From<ServiceError> for ApiError {
    fn from(e: ServiceError) -> Self {
        ApiError(e)
    }
}

/// Which body limit a route has (set per route by the router).
#[derive(Debug, Clone, Copy)]
pub struct BodyLimitOf(pub BodyKind);

/// A request body read whole, within its route's size limit and the read timeout: a client
/// that trickles its body holds its connection for the read timeout at most.
pub struct Body(pub Bytes);

impl FromRequest<HttpState> for Body {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &HttpState) -> Result<Self, ApiError> {
        let kind = req.extensions().get::<BodyLimitOf>().map_or(BodyKind::Scene, |b| b.0);
        let (limit, what) = match kind {
            BodyKind::Upload => (state.limits.max_upload_bytes, "model upload"),
            BodyKind::Record => (super::routes::MAX_RECORD_BYTES, "record"),
            BodyKind::Scene | BodyKind::None => (state.limits.max_request_bytes, "request body"),
        };
        let too_large = |size: u64| ServiceError::TooLarge { what: what.into(), size, limit: limit as u64 };
        // A declared length over the limit is refused before a byte of the body is read.
        if let Some(n) =
            req.headers().get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()?.parse::<u64>().ok())
            && n > limit as u64
        {
            return Err(too_large(n).into());
        }
        let read = Limited::new(req.into_body(), limit).collect();
        match tokio::time::timeout(state.limits.read_timeout, read).await {
            Err(_) => Err(ServiceError::ReadTimeout(format!(
                "the body did not arrive within {:?} (--read-timeout-s)",
                state.limits.read_timeout
            ))
            .into()),
            Ok(Err(e)) if e.downcast_ref::<LengthLimitError>().is_some() => {
                Err(too_large(limit as u64 + 1).into())
            }
            Ok(Err(e)) => Err(ServiceError::InvalidArgument(format!("reading the body: {e}")).into()),
            Ok(Ok(collected)) => Ok(Body(collected.to_bytes())),
        }
    }
}

/// A query string, or the service's 400 naming what is wrong with it.
pub struct Query<T>(pub T);

impl<T: DeserializeOwned + Send> FromRequestParts<HttpState> for Query<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &HttpState) -> Result<Self, ApiError> {
        axum::extract::Query::<T>::from_request_parts(parts, state).await.map(|q| Query(q.0)).map_err(
            |e: QueryRejection| {
                ServiceError::InvalidArgument(format!("query string: {}", e.body_text())).into()
            },
        )
    }
}

/// A path parameter, or the service's 400.
pub struct Path<T>(pub T);

impl<T: DeserializeOwned + Send> FromRequestParts<HttpState> for Path<T> {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &HttpState) -> Result<Self, ApiError> {
        axum::extract::Path::<T>::from_request_parts(parts, state).await.map(|p| Path(p.0)).map_err(
            |e: PathRejection| {
                let status = e.status();
                let msg = format!("path: {}", e.body_text());
                if status == StatusCode::INTERNAL_SERVER_ERROR {
                    ServiceError::Internal(msg).into()
                } else {
                    ServiceError::InvalidArgument(msg).into()
                }
            },
        )
    }
}
