//! gRPC adapter: `focusreg.v1.RegistrationService` over the dispatcher, plus the conversions
//! between protobuf messages and internal types. Health and reflection are wired in
//! [`super::server`].

use crate::pipeline::Method;
use std::sync::Arc;
use std::time::{Duration, Instant};

use bytes::{Bytes, BytesMut};
use tokio_stream::StreamExt;
use tonic::{Request, Response, Status, Streaming};

use super::auth::{ApiKeys, Role};
use super::dispatcher::{Dispatcher, RegisterCall, RegisterReply};
use super::error::ServiceError;
use super::metrics;
use super::proto::registration_service_server::RegistrationService;
use super::proto::{self, register_chunk, register_request, upload_model_chunk};
use super::registry::ModelView;
use super::scene_input::SceneInput;
use crate::cloud::Format;

/// The service implementation.
pub struct GrpcApi {
    pub dispatcher: Arc<Dispatcher>,
    /// Largest scene streamed to `RegisterStream`, in bytes; also the limit tonic applies to
    /// every message (`max_request_bytes`).
    pub max_request_bytes: usize,
    /// Largest model streamed to `UploadModel`, in bytes.
    pub max_upload_bytes: usize,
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

/// How much earlier than the client's `grpc-timeout` the service gives up on a call: enough to
/// come before tonic's own timer for the same header (started microseconds earlier, and
/// rounded to the same millisecond tick), so that the service's answer is the one sent.
pub const DEADLINE_MARGIN: Duration = Duration::from_millis(1);

/// The absolute deadline of a call, in the request's extensions.
#[derive(Debug, Clone, Copy)]
struct CallDeadline(Instant);

/// Wraps the RegistrationService server (between tonic's transport and the generated server)
/// and answers, the service's way, two failures that tonic otherwise answers by itself, before
/// or instead of the handlers, with other codes and without any metrics:
///
/// * an expiring `grpc-timeout`: tonic's transport runs its own timer for the header and
///   answers CANCELLED ("Timeout expired"), dropping the call. Here the deadline is taken when
///   the call arrives (before its message is read), [`DEADLINE_MARGIN`] ahead of tonic's, and
///   passed to the handlers; a call still running then is answered DEADLINE_EXCEEDED (504 over
///   HTTP), like a deadline the dispatcher detects, and counted.
/// * a unary message over `max_request_bytes`: tonic's decoder answers OUT_OF_RANGE; it is
///   RESOURCE_EXHAUSTED (413 over HTTP) like every other size limit, and counted. (No
///   [`ServiceError`] maps to OUT_OF_RANGE, so an answer with that code is tonic's.)
///
/// It is also where access control happens, before the call's message is read: the
/// `authorization` metadata (`Bearer <key>`) must carry a key of the role the RPC needs
/// (`UploadModel`, `DeleteModel`: admin; the others: client), else UNAUTHENTICATED or
/// PERMISSION_DENIED.
#[derive(Debug, Clone)]
pub struct CallBoundary<S> {
    inner: S,
    keys: Arc<ApiKeys>,
}

impl<S> CallBoundary<S> {
    pub fn new(inner: S, keys: Arc<ApiKeys>) -> Self {
        Self { inner, keys }
    }
}

/// The role an RPC needs.
fn role_of_rpc(rpc: &str) -> Role {
    match rpc {
        "Register" | "RegisterStream" | "ListModels" | "GetModel" => Role::Client,
        // Uploads, deletes and anything unknown.
        _ => Role::Admin,
    }
}

impl<S: tonic::server::NamedService> tonic::server::NamedService for CallBoundary<S> {
    const NAME: &'static str = S::NAME;
}

/// The RPC name of a request path, for metrics.
fn rpc_name(path: &str) -> &'static str {
    const RPCS: [&str; 6] =
        ["Register", "RegisterStream", "ListModels", "GetModel", "DeleteModel", "UploadModel"];
    let method = path.rsplit('/').next().unwrap_or_default();
    RPCS.into_iter().find(|r| *r == method).unwrap_or("unknown")
}

type BoxResponse = std::pin::Pin<
    Box<
        dyn Future<Output = Result<axum::http::Response<tonic::body::Body>, std::convert::Infallible>> + Send,
    >,
>;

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
        let rpc = rpc_name(req.uri().path());
        let presented = req.headers().get(axum::http::header::AUTHORIZATION).map(|v| v.as_bytes());
        if let Err(e) = self.keys.authorize(presented, role_of_rpc(rpc)) {
            let status = observe::<()>(rpc, t0, Err(e)).expect_err("an error");
            return Box::pin(async move { Ok(status.into_http()) });
        }
        let deadline = req
            .headers()
            .get("grpc-timeout")
            .and_then(|v| v.to_str().ok())
            .and_then(parse_grpc_timeout)
            .map(|d| t0 + d.saturating_sub(DEADLINE_MARGIN));
        if let Some(d) = deadline {
            req.extensions_mut().insert(CallDeadline(d));
        }
        let call = self.inner.call(req);
        Box::pin(async move {
            let answer = match deadline {
                None => call.await,
                Some(d) => match tokio::time::timeout_at(d.into(), call).await {
                    Ok(answer) => answer,
                    Err(_) => {
                        let e = ServiceError::DeadlineExceeded("before the call was answered".into());
                        let status = observe::<()>(rpc, t0, Err(e)).expect_err("an error");
                        return Ok(status.into_http());
                    }
                },
            };
            let mut resp = answer?;
            if resp.headers().get("grpc-status").is_some_and(|v| v == "11") {
                let code = tonic::Code::ResourceExhausted as i32;
                resp.headers_mut().insert("grpc-status", code.into());
                metrics::error("too_large");
                metrics::request(rpc, "too_large", t0.elapsed());
            }
            Ok(resp)
        })
    }
}

/// Records the request metrics of an RPC's outcome.
fn observe<T>(rpc: &'static str, t0: Instant, r: Result<T, ServiceError>) -> Result<T, Status> {
    let code = match &r {
        Ok(_) => "ok",
        Err(e) => {
            metrics::error(e.kind());
            e.kind()
        }
    };
    metrics::request(rpc, code, t0.elapsed());
    r.map_err(Status::from)
}

type CallOptions = (Option<usize>, Option<f64>, Option<Method>);

fn options(o: Option<proto::RegisterOptions>) -> Result<CallOptions, ServiceError> {
    let o = o.unwrap_or_default();
    let method = match proto::Method::try_from(o.method) {
        Ok(proto::Method::Unspecified | proto::Method::Auto) => None,
        Ok(proto::Method::Geometric) => Some(Method::Geometric),
        Ok(proto::Method::Learned) => Some(Method::LearnedFocusing),
        Ok(proto::Method::LearnedMatching) => Some(Method::LearnedMatching),
        Ok(proto::Method::LearnedFull) => Some(Method::LearnedFull),
        Ok(proto::Method::Masked) => Some(Method::Masked),
        Ok(proto::Method::LearnedMasked) => Some(Method::LearnedMasked),
        Ok(proto::Method::Cascade) => Some(Method::Cascade),
        Err(_) => return Err(ServiceError::InvalidArgument(format!("unknown method {}", o.method))),
    };
    let max = (o.max_instances > 0).then_some(o.max_instances as usize);
    Ok((max, o.min_confidence, method))
}

fn reply(r: RegisterReply) -> proto::RegisterResponse {
    let t = &r.registration.timing;
    proto::RegisterResponse {
        instances: r
            .registration
            .instances
            .iter()
            .map(|i| {
                let q = i.pose.rotation;
                let tr = i.pose.translation.vector;
                proto::Instance {
                    pose: crate::geometry::transform::pose_to_row_major(&i.pose).to_vec(),
                    rotation: Some(proto::Quaternion { w: q.w, x: q.i, y: q.j, z: q.k }),
                    translation: Some(proto::Vec3 { x: tr.x, y: tr.y, z: tr.z }),
                    confidence: i.confidence,
                    center: Some(proto::Vec3 { x: i.center.x, y: i.center.y, z: i.center.z }),
                    inlier_ratio: i.inlier_ratio,
                }
            })
            .collect(),
        timing: Some(proto::Timing {
            queue_ms: t.queue,
            preprocess_ms: t.preprocess,
            focus_ms: t.focus,
            match_ms: t.matching,
            refine_ms: t.refine,
            total_ms: t.total,
        }),
        model_id: r.model_id,
        model_version: r.model_version,
    }
}

/// A registry view as the protobuf message.
pub fn model_info(v: &ModelView) -> proto::ModelInfo {
    let status = match v.status.as_str() {
        "pending" => proto::ModelStatus::Pending,
        "ready" => proto::ModelStatus::Ready,
        "failed" => proto::ModelStatus::Failed,
        _ => proto::ModelStatus::Unspecified,
    };
    proto::ModelInfo {
        id: v.id.clone(),
        version: v.version,
        status: status as i32,
        error: v.error.clone().unwrap_or_default(),
        diameter_m: v.diameter_m.unwrap_or(0.0),
        voxel_size_m: v.voxel_size_m.unwrap_or(0.0),
        num_vertices: v.num_vertices,
        num_faces: v.num_faces,
        num_samples: v.num_samples.unwrap_or(0),
        feature_version: v.feature_version,
        created: v.created.clone(),
        pending_version: v.pending_version,
        source_format: v.source_format.clone(),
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
        let t0 = Instant::now();
        let deadline = deadline_of(&req);
        let r = async {
            let m = req.into_inner();
            let scene = match m.scene {
                Some(register_request::Scene::XyzF32(b)) => SceneInput::XyzF32(b),
                Some(register_request::Scene::File(b)) => SceneInput::File(b),
                None => return Err(ServiceError::InvalidArgument("no scene: set xyz_f32 or file".into())),
            };
            let (max_instances, min_confidence, method) = options(m.options)?;
            let call =
                RegisterCall { model_id: m.model_id, scene, max_instances, min_confidence, method, deadline };
            self.dispatcher.register(call).await.map(reply)
        }
        .await;
        observe("Register", t0, r).map(Response::new)
    }

    async fn register_stream(
        &self,
        req: Request<Streaming<proto::RegisterChunk>>,
    ) -> Result<Response<proto::RegisterResponse>, Status> {
        let t0 = Instant::now();
        let deadline = deadline_of(&req);
        let r = async {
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
            let scene = match proto::SceneEncoding::try_from(header.encoding) {
                Ok(proto::SceneEncoding::Unspecified | proto::SceneEncoding::XyzF32) => {
                    SceneInput::XyzF32(data)
                }
                Ok(proto::SceneEncoding::File) => SceneInput::File(data),
                Err(_) => {
                    return Err(ServiceError::InvalidArgument(format!(
                        "unknown encoding {}",
                        header.encoding
                    )));
                }
            };
            let (max_instances, min_confidence, method) = options(header.options)?;
            let call = RegisterCall {
                model_id: header.model_id,
                scene,
                max_instances,
                min_confidence,
                method,
                deadline,
            };
            self.dispatcher.register(call).await.map(reply)
        }
        .await;
        observe("RegisterStream", t0, r).map(Response::new)
    }

    async fn list_models(
        &self,
        _: Request<proto::ListModelsRequest>,
    ) -> Result<Response<proto::ListModelsResponse>, Status> {
        let t0 = Instant::now();
        let models = self.dispatcher.list_models().iter().map(model_info).collect();
        observe("ListModels", t0, Ok(proto::ListModelsResponse { models })).map(Response::new)
    }

    async fn get_model(
        &self,
        req: Request<proto::GetModelRequest>,
    ) -> Result<Response<proto::ModelInfo>, Status> {
        let t0 = Instant::now();
        let r = self.dispatcher.get_model(&req.into_inner().id).map(|v| model_info(&v));
        observe("GetModel", t0, r).map(Response::new)
    }

    async fn delete_model(
        &self,
        req: Request<proto::DeleteModelRequest>,
    ) -> Result<Response<proto::DeleteModelResponse>, Status> {
        let t0 = Instant::now();
        let r = self
            .dispatcher
            .delete_model(req.into_inner().id)
            .await
            .map(|_| proto::DeleteModelResponse { deleted: true });
        observe("DeleteModel", t0, r).map(Response::new)
    }

    async fn upload_model(
        &self,
        req: Request<Streaming<proto::UploadModelChunk>>,
    ) -> Result<Response<proto::ModelInfo>, Status> {
        let t0 = Instant::now();
        let r = async {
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
            let format =
                match header.format.as_str() {
                    "" => None,
                    f => Some(Format::from_extension(f).ok_or_else(|| {
                        ServiceError::InvalidArgument(format!("unknown model format {f:?}"))
                    })?),
                };
            self.dispatcher.upload_model(header.id, data, format).await.map(|v| model_info(&v))
        }
        .await;
        observe("UploadModel", t0, r).map(Response::new)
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
}
