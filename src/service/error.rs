//! The one error type of the service layer, and its exhaustive mapping to HTTP statuses and
//! gRPC codes: both protocols answer every failure the same way.

use std::time::Duration;

use axum::http::StatusCode;

use crate::cloud::CloudError;
use crate::pipeline::PipelineError;

/// Why a request failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ServiceError {
    /// Malformed input: bad file, NaN points, bad id, bad option.
    #[error("{0}")]
    InvalidArgument(String),
    /// No model (or camera, ...) of that id.
    #[error("{what} '{id}' not found")]
    NotFound { what: &'static str, id: String },
    /// A conflicting operation is under way (an upload of the same id still being prepared).
    #[error("{0}")]
    AlreadyExists(String),
    /// The model exists but has no ready version to serve yet, or its preparation failed.
    #[error("model '{id}' is not ready ({state})")]
    NotReady { id: String, state: String },
    #[error("{what} of {size} exceeds the limit of {limit}")]
    TooLarge { what: String, size: u64, limit: u64 },
    /// Admission control: too many requests in flight or queued.
    #[error("server overloaded ({reason}); retry after {}s", retry_after.as_secs())]
    Overloaded { reason: String, retry_after: Duration },
    /// Not ready to serve (starting, shutting down).
    #[error("service unavailable: {0}")]
    Unavailable(String),
    #[error("deadline exceeded {0}")]
    DeadlineExceeded(String),
    /// The client went away; nobody reads this answer.
    #[error("request cancelled")]
    Cancelled,
    #[error("internal error: {0}")]
    Internal(String),
    /// No API key, or one the server does not know.
    #[error("unauthenticated: {0}")]
    Unauthenticated(String),
    /// A known API key whose role may not do this.
    #[error("permission denied: {0}")]
    PermissionDenied(String),
    /// The client did not send its request (headers or body) within the read timeout.
    #[error("request not received in time: {0}")]
    ReadTimeout(String),
    /// No such route (HTTP) or method (gRPC).
    #[error("no route {0}")]
    UnknownRoute(String),
    /// The route exists, the HTTP method does not.
    #[error("method not allowed: {0}")]
    MethodNotAllowed(String),
}

impl ServiceError {
    pub fn model_not_found(id: &str) -> Self {
        ServiceError::NotFound { what: "model", id: id.to_string() }
    }

    /// HTTP status of each kind.
    pub fn http_status(&self) -> StatusCode {
        match self {
            ServiceError::InvalidArgument(_) => StatusCode::BAD_REQUEST,
            ServiceError::NotFound { .. } => StatusCode::NOT_FOUND,
            ServiceError::AlreadyExists(_) => StatusCode::CONFLICT,
            ServiceError::NotReady { .. } => StatusCode::CONFLICT,
            ServiceError::TooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ServiceError::Overloaded { .. } => StatusCode::TOO_MANY_REQUESTS,
            ServiceError::Unavailable(_) => StatusCode::SERVICE_UNAVAILABLE,
            ServiceError::DeadlineExceeded(_) => StatusCode::GATEWAY_TIMEOUT,
            // nginx's "client closed request": nobody sees it, but logs and metrics do.
            ServiceError::Cancelled => StatusCode::from_u16(499).expect("499 is a valid status"),
            ServiceError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
            ServiceError::Unauthenticated(_) => StatusCode::UNAUTHORIZED,
            ServiceError::PermissionDenied(_) => StatusCode::FORBIDDEN,
            ServiceError::ReadTimeout(_) => StatusCode::REQUEST_TIMEOUT,
            ServiceError::UnknownRoute(_) => StatusCode::NOT_FOUND,
            ServiceError::MethodNotAllowed(_) => StatusCode::METHOD_NOT_ALLOWED,
        }
    }

    /// gRPC code of each kind.
    pub fn grpc_code(&self) -> tonic::Code {
        match self {
            ServiceError::InvalidArgument(_) => tonic::Code::InvalidArgument,
            ServiceError::NotFound { .. } => tonic::Code::NotFound,
            ServiceError::AlreadyExists(_) => tonic::Code::AlreadyExists,
            ServiceError::NotReady { .. } => tonic::Code::FailedPrecondition,
            ServiceError::TooLarge { .. } => tonic::Code::ResourceExhausted,
            ServiceError::Overloaded { .. } => tonic::Code::ResourceExhausted,
            ServiceError::Unavailable(_) => tonic::Code::Unavailable,
            ServiceError::DeadlineExceeded(_) => tonic::Code::DeadlineExceeded,
            ServiceError::Cancelled => tonic::Code::Cancelled,
            ServiceError::Internal(_) => tonic::Code::Internal,
            ServiceError::Unauthenticated(_) => tonic::Code::Unauthenticated,
            ServiceError::PermissionDenied(_) => tonic::Code::PermissionDenied,
            ServiceError::ReadTimeout(_) => tonic::Code::DeadlineExceeded,
            ServiceError::UnknownRoute(_) => tonic::Code::Unimplemented,
            ServiceError::MethodNotAllowed(_) => tonic::Code::Unimplemented,
        }
    }

    /// Seconds a client should wait before retrying, for overload.
    pub fn retry_after(&self) -> Option<Duration> {
        match self {
            ServiceError::Overloaded { retry_after, .. } => Some(*retry_after),
            _ => None,
        }
    }

    /// Short machine-readable kind, used in JSON bodies and metric labels.
    pub fn kind(&self) -> &'static str {
        match self {
            ServiceError::InvalidArgument(_) => "invalid_argument",
            ServiceError::NotFound { .. } => "not_found",
            ServiceError::AlreadyExists(_) => "already_exists",
            ServiceError::NotReady { .. } => "not_ready",
            ServiceError::TooLarge { .. } => "too_large",
            ServiceError::Overloaded { .. } => "overloaded",
            ServiceError::Unavailable(_) => "unavailable",
            ServiceError::DeadlineExceeded(_) => "deadline_exceeded",
            ServiceError::Cancelled => "cancelled",
            ServiceError::Internal(_) => "internal",
            ServiceError::Unauthenticated(_) => "unauthenticated",
            ServiceError::PermissionDenied(_) => "permission_denied",
            ServiceError::ReadTimeout(_) => "read_timeout",
            ServiceError::UnknownRoute(_) => "unknown_route",
            ServiceError::MethodNotAllowed(_) => "method_not_allowed",
        }
    }

    /// Every kind, for the metrics that pre-register a series per kind and the docs.
    pub const KINDS: [&'static str; 15] = [
        "invalid_argument",
        "not_found",
        "already_exists",
        "not_ready",
        "too_large",
        "overloaded",
        "unavailable",
        "deadline_exceeded",
        "cancelled",
        "internal",
        "unauthenticated",
        "permission_denied",
        "read_timeout",
        "unknown_route",
        "method_not_allowed",
    ];
}

/// The metadata key (gRPC) and header (HTTP) naming an error's kind, so that clients and the
/// metrics layer tell apart failures that share a status code (too_large and overloaded are
/// both RESOURCE_EXHAUSTED).
pub const KIND_HEADER: &str = "focusreg-error-kind";

impl From<ServiceError> for tonic::Status {
    fn from(e: ServiceError) -> Self {
        let mut status = tonic::Status::new(e.grpc_code(), e.to_string());
        if let Some(after) = e.retry_after()
            && let Ok(v) = after.as_secs().max(1).to_string().parse()
        {
            status.metadata_mut().insert("retry-after", v);
        }
        status.metadata_mut().insert(KIND_HEADER, tonic::metadata::MetadataValue::from_static(e.kind()));
        status
    }
}

impl From<CloudError> for ServiceError {
    fn from(e: CloudError) -> Self {
        match e {
            CloudError::TooLarge { what, count, limit } => {
                ServiceError::TooLarge { what: what.to_string(), size: count, limit: limit as u64 }
            }
            CloudError::Io { .. } => ServiceError::Internal(e.to_string()),
            other => ServiceError::InvalidArgument(other.to_string()),
        }
    }
}

impl From<PipelineError> for ServiceError {
    fn from(e: PipelineError) -> Self {
        match e {
            PipelineError::Expired => ServiceError::DeadlineExceeded("while registering".into()),
            // Every other pipeline error is a property of the scene the client sent.
            PipelineError::Scene(e) => ServiceError::InvalidArgument(e.to_string()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_maps_to_the_documented_pair() {
        let cases = [
            (ServiceError::InvalidArgument("x".into()), 400, tonic::Code::InvalidArgument),
            (ServiceError::model_not_found("m"), 404, tonic::Code::NotFound),
            (ServiceError::AlreadyExists("m".into()), 409, tonic::Code::AlreadyExists),
            (
                ServiceError::NotReady { id: "m".into(), state: "pending".into() },
                409,
                tonic::Code::FailedPrecondition,
            ),
            (
                ServiceError::TooLarge { what: "body".into(), size: 2, limit: 1 },
                413,
                tonic::Code::ResourceExhausted,
            ),
            (
                ServiceError::Overloaded { reason: "full".into(), retry_after: Duration::from_secs(2) },
                429,
                tonic::Code::ResourceExhausted,
            ),
            (ServiceError::Unavailable("starting".into()), 503, tonic::Code::Unavailable),
            (ServiceError::DeadlineExceeded("in queue".into()), 504, tonic::Code::DeadlineExceeded),
            (ServiceError::Cancelled, 499, tonic::Code::Cancelled),
            (ServiceError::Internal("bug".into()), 500, tonic::Code::Internal),
            (ServiceError::Unauthenticated("no key".into()), 401, tonic::Code::Unauthenticated),
            (ServiceError::PermissionDenied("client".into()), 403, tonic::Code::PermissionDenied),
            (ServiceError::ReadTimeout("body".into()), 408, tonic::Code::DeadlineExceeded),
            (ServiceError::UnknownRoute("GET /v2".into()), 404, tonic::Code::Unimplemented),
            (ServiceError::MethodNotAllowed("PATCH /v1/models".into()), 405, tonic::Code::Unimplemented),
        ];
        let mut kinds = Vec::new();
        for (e, http, grpc) in cases {
            assert_eq!(e.http_status().as_u16(), http, "{e:?}");
            assert_eq!(e.grpc_code(), grpc, "{e:?}");
            assert_eq!(tonic::Status::from(e.clone()).metadata().get(KIND_HEADER).unwrap(), e.kind());
            kinds.push(e.kind());
        }
        // Every variant is in the table above and in KINDS, once.
        assert_eq!(kinds, ServiceError::KINDS);
    }

    #[test]
    fn overload_carries_retry_after_on_grpc() {
        let s: tonic::Status =
            ServiceError::Overloaded { reason: "queue".into(), retry_after: Duration::from_secs(3) }.into();
        assert_eq!(s.metadata().get("retry-after").unwrap(), "3");
        assert_eq!(s.code(), tonic::Code::ResourceExhausted);
    }
}
