//! gRPC adapter: `focusreg.v1.RegistrationService` over the dispatcher (conversions in
//! [`super::convert`]), and [`CallBoundary`], the tower layer every call of it passes through:
//! access, deadline and metrics. Health and reflection are wired in [`super::server`].

use std::sync::Arc;
use std::time::{Duration, Instant};

use bytes::{Bytes, BytesMut};
use tokio_stream::StreamExt;
use tonic::{Request, Response, Status, Streaming};

use super::auth::{ApiKeys, Role};
use super::cameras::{AppliedCamera, CameraParts};
use super::convert::{
    camera_from_proto, camera_parts_from_proto, camera_to_proto, format_by_name, model_ids, model_info,
    options_from_proto, register_response, scene_from_proto, server_info, streamed_scene, units_by_name,
};
use super::dispatcher::Dispatcher;
use super::error::{KIND_HEADER, ServiceError};
use super::metrics;
use super::proto::registration_service_server::RegistrationService;
use super::proto::{self, register_chunk, upload_model_chunk};

/// The service implementation.
pub struct GrpcApi {
    pub dispatcher: Arc<Dispatcher>,
    /// Largest scene streamed to `RegisterStream`, in bytes; also the limit tonic applies to
    /// every message (`max_request_bytes`).
    pub max_request_bytes: usize,
    /// Largest model streamed to `UploadModel`, in bytes.
    pub max_upload_bytes: usize,
}

/// The RPCs and the role each needs when API keys are configured.
pub const RPCS: [(&str, Role); 11] = [
    ("Register", Role::Client),
    ("RegisterStream", Role::Client),
    ("ListModels", Role::Client),
    ("GetModel", Role::Client),
    ("GetInfo", Role::Client),
    ("DeleteModel", Role::Admin),
    ("UploadModel", Role::Admin),
    // A camera's pose decides where the robot goes: changing it is an admin's.
    ("PutCamera", Role::Admin),
    ("GetCamera", Role::Client),
    ("ListCameras", Role::Client),
    ("DeleteCamera", Role::Admin),
];

/// The RPC of a request path and the role it needs; unknown methods need the client role
/// (tonic answers them UNIMPLEMENTED after the check).
fn rpc_of(path: &str) -> (&'static str, Role) {
    let method = path.rsplit('/').next().unwrap_or_default();
    RPCS.into_iter().find(|(r, _)| *r == method).unwrap_or(("unknown", Role::Client))
}

/// Parses a `grpc-timeout` header value (`<digits><unit>`, unit one of H M S m u n).
pub fn parse_grpc_timeout(v: &str) -> Option<Duration> {
    let (num, unit) = v.split_at(v.len().checked_sub(1)?);
    if num.is_empty() || num.len() > 8 || !num.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let n: u64 = num.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// How much earlier than the client's `grpc-timeout` the service gives up on a call: enough to
/// come before tonic's own timer for the same header (started microseconds earlier, and
/// rounded to the same millisecond tick), so that the service's answer is the one sent.
pub const DEADLINE_MARGIN: Duration = Duration::from_millis(1);

/// The absolute deadline of a call, in the request's extensions.
#[derive(Debug, Clone, Copy)]
struct CallDeadline(Instant);

/// A call's deadline as [`CallBoundary`] set it when the call arrived; without one (the
/// service used on its own), from the `grpc-timeout` header, counted from now.
fn deadline_of<T>(req: &Request<T>) -> Option<Instant> {
    if let Some(CallDeadline(d)) = req.extensions().get::<CallDeadline>() {
        return Some(*d);
    }
    req.metadata()
        .get("grpc-timeout")
        .and_then(|v| v.to_str().ok())
        .and_then(parse_grpc_timeout)
        .map(|d| Instant::now() + d)
}

/// Wraps the RegistrationService server (between tonic's transport and the generated server).
/// Every call passes it, so it is where the things every call needs happen once:
///
/// * access control, before the call's message is read: the `authorization` metadata
///   (`Bearer <key>`) must carry a key of the role the RPC needs ([`RPCS`]);
/// * the deadline: the client's `grpc-timeout` (taken when the call arrives, before its message
///   is read, [`DEADLINE_MARGIN`] ahead of tonic's own timer for the header, which would answer
///   CANCELLED), or the server's default: every call is bounded, however slowly its client
///   sends; a call still running then is answered DEADLINE_EXCEEDED;
/// * a unary message over `max_request_bytes`: tonic's decoder answers OUT_OF_RANGE; it is
///   RESOURCE_EXHAUSTED (413 over HTTP) like every other size limit;
/// * metrics of every answer, by RPC and outcome (the error kind from the answer's
///   `focusreg-error-kind` metadata).
#[derive(Debug, Clone)]
pub struct CallBoundary<S> {
    inner: S,
    keys: Arc<ApiKeys>,
    default_timeout: Duration,
}

impl<S> CallBoundary<S> {
    pub fn new(inner: S, keys: Arc<ApiKeys>, default_timeout: Duration) -> Self {
        Self { inner, keys, default_timeout }
    }
}

impl<S: tonic::server::NamedService> tonic::server::NamedService for CallBoundary<S> {
    const NAME: &'static str = S::NAME;
}

type BoxResponse = std::pin::Pin<
    Box<
        dyn Future<Output = Result<axum::http::Response<tonic::body::Body>, std::convert::Infallible>> + Send,
    >,
>;

/// The outcome of an answer for metrics: `ok`, or the kind of the error it carries.
fn outcome(resp: &axum::http::Response<tonic::body::Body>) -> &'static str {
    let Some(status) = resp.headers().get("grpc-status") else { return "ok" };
    if status == "0" {
        return "ok";
    }
    if let Some(kind) = resp.headers().get(KIND_HEADER).and_then(|v| v.to_str().ok())
        && let Some(k) = ServiceError::KINDS.iter().find(|k| **k == kind)
    {
        return k;
    }
    match status.to_str().unwrap_or_default() {
        // tonic's own answers: an unknown method, an oversized message (rewritten below).
        "12" => "unknown_route",
        "8" | "11" => "too_large",
        "1" => "cancelled",
        "4" => "deadline_exceeded",
        _ => "internal",
    }
}

impl<S, B> tonic::codegen::Service<axum::http::Request<B>> for CallBoundary<S>
where
    S: tonic::codegen::Service<
            axum::http::Request<B>,
            Response = axum::http::Response<tonic::body::Body>,
            Error = std::convert::Infallible,
        >,
    S::Future: Send + 'static,
{
    type Response = axum::http::Response<tonic::body::Body>;
    type Error = std::convert::Infallible;
    type Future = BoxResponse;

    fn poll_ready(&mut self, cx: &mut std::task::Context<'_>) -> std::task::Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut req: axum::http::Request<B>) -> Self::Future {
        let t0 = Instant::now();
        let (rpc, needed) = rpc_of(req.uri().path());
        let done = move |resp: axum::http::Response<tonic::body::Body>| {
            let code = outcome(&resp);
            if code != "ok" {
                metrics::error(code);
            }
            metrics::request(rpc, code, t0.elapsed());
            Ok(resp)
        };
        let presented = req.headers().get(axum::http::header::AUTHORIZATION).map(|v| v.as_bytes());
        if let Err(e) = self.keys.authorize(presented, needed) {
            return Box::pin(async move { done(Status::from(e).into_http()) });
        }
        let timeout = req
            .headers()
            .get("grpc-timeout")
            .and_then(|v| v.to_str().ok())
            .and_then(parse_grpc_timeout)
            .map_or(self.default_timeout, |d| d.saturating_sub(DEADLINE_MARGIN));
        let deadline = t0 + timeout;
        req.extensions_mut().insert(CallDeadline(deadline));
        let call = self.inner.call(req);
        Box::pin(async move {
            let mut resp = match tokio::time::timeout_at(deadline.into(), call).await {
                Ok(answer) => answer?,
                Err(_) => {
                    let e = ServiceError::DeadlineExceeded("before the call was answered".into());
                    return done(Status::from(e).into_http());
                }
            };
            if resp.headers().get("grpc-status").is_some_and(|v| v == "11") {
                let code = tonic::Code::ResourceExhausted as i32;
                resp.headers_mut().insert("grpc-status", code.into());
                resp.headers_mut().insert(KIND_HEADER, axum::http::HeaderValue::from_static("too_large"));
            }
            done(resp)
        })
    }
}

/// A failed read of a request stream. tonic answers a message over its size limit with
/// OUT_OF_RANGE; that is a size limit like the others (RESOURCE_EXHAUSTED), not bad input.
fn stream_error(s: Status, max_message: usize) -> ServiceError {
    if s.code() == tonic::Code::OutOfRange {
        ServiceError::TooLarge {
            what: "stream message".into(),
            size: (max_message as u64).saturating_add(1),
            limit: max_message as u64,
        }
    } else {
        ServiceError::InvalidArgument(format!("stream error: {}", s.message()))
    }
}

/// Concatenates a stream's data chunks after its header, refusing more than `limit` bytes in
/// all (`what` names them in the error) and messages over `max_message` bytes.
async fn collect<M, H>(
    mut stream: Streaming<M>,
    limit: usize,
    what: &str,
    max_message: usize,
    split: impl Fn(M) -> Option<Result<H, Bytes>>,
) -> Result<(H, Bytes), ServiceError> {
    let first = stream
        .next()
        .await
        .ok_or_else(|| ServiceError::InvalidArgument("empty stream: send a header first".into()))?
        .map_err(|s| stream_error(s, max_message))?;
    let header = match split(first) {
        Some(Ok(h)) => h,
        _ => return Err(ServiceError::InvalidArgument("the first message must be the header".into())),
    };
    let mut buf = BytesMut::new();
    while let Some(msg) = stream.next().await {
        let msg = msg.map_err(|s| stream_error(s, max_message))?;
        match split(msg) {
            Some(Err(data)) => {
                if buf.len() + data.len() > limit {
                    return Err(ServiceError::TooLarge {
                        what: what.to_string(),
                        size: (buf.len() + data.len()) as u64,
                        limit: limit as u64,
                    });
                }
                buf.extend_from_slice(&data);
            }
            Some(Ok(_)) => return Err(ServiceError::InvalidArgument("a second header in the stream".into())),
            None => return Err(ServiceError::InvalidArgument("a message without content".into())),
        }
    }
    Ok((header, buf.freeze()))
}

#[tonic::async_trait]
impl RegistrationService for GrpcApi {
    async fn register(
        &self,
        req: Request<proto::RegisterRequest>,
    ) -> Result<Response<proto::RegisterResponse>, Status> {
        let deadline = deadline_of(&req);
        let m = req.into_inner();
        let (parts, camera) = self.camera_parts(m.options.as_ref()).await?;
        let options = options_from_proto(m.options.clone(), &parts)?;
        let scene = scene_from_proto(m.scene, &parts.depth, &options)?;
        let call = options.call(model_ids(m.model_id, m.model_ids), scene, deadline, camera);
        let reply = self.dispatcher.register(call).await?;
        Ok(Response::new(register_response(&reply)))
    }

    async fn register_stream(
        &self,
        req: Request<Streaming<proto::RegisterChunk>>,
    ) -> Result<Response<proto::RegisterResponse>, Status> {
        let deadline = deadline_of(&req);
        let (header, data) = collect(
            req.into_inner(),
            self.max_request_bytes,
            "streamed scene",
            self.max_request_bytes,
            |m: proto::RegisterChunk| {
                m.part.map(|p| match p {
                    register_chunk::Part::Header(h) => Ok(h),
                    register_chunk::Part::Data(d) => Err(d),
                })
            },
        )
        .await?;
        let (parts, camera) = self.camera_parts(header.options.as_ref()).await?;
        let options = options_from_proto(header.options.clone(), &parts)?;
        let scene = streamed_scene(header.encoding, data, &parts.depth, &options)?;
        let call = options.call(model_ids(header.model_id, header.model_ids), scene, deadline, camera);
        let reply = self.dispatcher.register(call).await?;
        Ok(Response::new(register_response(&reply)))
    }

    async fn list_models(
        &self,
        _: Request<proto::ListModelsRequest>,
    ) -> Result<Response<proto::ListModelsResponse>, Status> {
        let models = self.dispatcher.list_models().iter().map(model_info).collect();
        Ok(Response::new(proto::ListModelsResponse { models }))
    }

    async fn get_model(
        &self,
        req: Request<proto::GetModelRequest>,
    ) -> Result<Response<proto::ModelInfo>, Status> {
        let v = self.dispatcher.get_model(&req.into_inner().id)?;
        Ok(Response::new(model_info(&v)))
    }

    async fn delete_model(
        &self,
        req: Request<proto::DeleteModelRequest>,
    ) -> Result<Response<proto::DeleteModelResponse>, Status> {
        self.dispatcher.delete_model(req.into_inner().id).await?;
        Ok(Response::new(proto::DeleteModelResponse { deleted: true }))
    }

    async fn upload_model(
        &self,
        req: Request<Streaming<proto::UploadModelChunk>>,
    ) -> Result<Response<proto::ModelInfo>, Status> {
        let deadline = deadline_of(&req);
        let (header, data) = collect(
            req.into_inner(),
            self.max_upload_bytes,
            "streamed model upload",
            self.max_request_bytes,
            |m: proto::UploadModelChunk| {
                m.part.map(|p| match p {
                    upload_model_chunk::Part::Header(h) => Ok(h),
                    upload_model_chunk::Part::Data(d) => Err(d),
                })
            },
        )
        .await?;
        let format = format_by_name(&header.format)?;
        let units = units_by_name(&header.units)?;
        let v = self.dispatcher.upload_model(header.id, data, format, units, deadline).await?;
        Ok(Response::new(model_info(&v)))
    }

    async fn get_info(
        &self,
        _: Request<proto::GetInfoRequest>,
    ) -> Result<Response<proto::ServerInfo>, Status> {
        Ok(Response::new(server_info(self.dispatcher.info())))
    }

    async fn put_camera(&self, req: Request<proto::Camera>) -> Result<Response<proto::Camera>, Status> {
        let (id, spec) = camera_from_proto(req.into_inner());
        let c = self.dispatcher.put_camera(id, spec).await?;
        Ok(Response::new(camera_to_proto(&c)))
    }

    async fn get_camera(
        &self,
        req: Request<proto::GetCameraRequest>,
    ) -> Result<Response<proto::Camera>, Status> {
        let c = self.dispatcher.get_camera(req.into_inner().id).await?;
        Ok(Response::new(camera_to_proto(&c)))
    }

    async fn list_cameras(
        &self,
        _: Request<proto::ListCamerasRequest>,
    ) -> Result<Response<proto::ListCamerasResponse>, Status> {
        let cameras = self.dispatcher.list_cameras().await?.iter().map(camera_to_proto).collect();
        Ok(Response::new(proto::ListCamerasResponse { cameras }))
    }

    async fn delete_camera(
        &self,
        req: Request<proto::DeleteCameraRequest>,
    ) -> Result<Response<proto::DeleteCameraResponse>, Status> {
        self.dispatcher.delete_camera(req.into_inner().id).await?;
        Ok(Response::new(proto::DeleteCameraResponse { deleted: true }))
    }
}

impl GrpcApi {
    /// The camera parts of a request's options, completed by its named camera.
    async fn camera_parts(
        &self,
        o: Option<&proto::RegisterOptions>,
    ) -> Result<(CameraParts, Option<AppliedCamera>), ServiceError> {
        let name = o.map(|o| o.camera.clone()).unwrap_or_default();
        self.dispatcher.with_camera(&name, camera_parts_from_proto(o)).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grpc_timeout_values() {
        assert_eq!(parse_grpc_timeout("5S"), Some(Duration::from_secs(5)));
        assert_eq!(parse_grpc_timeout("250m"), Some(Duration::from_millis(250)));
        assert_eq!(parse_grpc_timeout("1H"), Some(Duration::from_secs(3600)));
        assert_eq!(parse_grpc_timeout("10n"), Some(Duration::from_nanos(10)));
        for bad in ["", "S", "5", "5x", "-5S", "123456789S", "1.5S"] {
            assert_eq!(parse_grpc_timeout(bad), None, "{bad}");
        }
    }

    #[test]
    fn every_rpc_of_the_service_has_a_role() {
        use prost::Message;
        let fds = prost_types::FileDescriptorSet::decode(super::super::proto::FILE_DESCRIPTOR_SET).unwrap();
        let service =
            fds.file.iter().flat_map(|f| &f.service).find(|s| s.name() == "RegistrationService").unwrap();
        let mut declared: Vec<&str> = service.method.iter().map(|m| m.name()).collect();
        let mut listed: Vec<&str> = RPCS.iter().map(|r| r.0).collect();
        declared.sort();
        listed.sort();
        assert_eq!(declared, listed, "RPCS and the proto disagree");
        for (rpc, role) in RPCS {
            let admin = matches!(rpc, "UploadModel" | "DeleteModel" | "PutCamera" | "DeleteCamera");
            assert_eq!(role == Role::Admin, admin, "{rpc}");
        }
        assert_eq!(rpc_of("/focusreg.v1.RegistrationService/GetInfo"), ("GetInfo", Role::Client));
        assert_eq!(rpc_of("/focusreg.v1.RegistrationService/Nope").0, "unknown");
    }
}
