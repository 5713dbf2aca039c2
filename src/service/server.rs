//! Start-up and shutdown of the service: registry load, workers, both listeners, health, and
//! a graceful drain.
//!
//! Order at start: bind both ports (so clients see the process is there) with health
//! NOT_SERVING, load the registry, start the workers, run a warm-up registration, then SERVING.
//! On SIGTERM / Ctrl-C: NOT_SERVING (readiness off, so load balancers stop sending), stop
//! accepting, let requests in flight finish within the drain bound, stop the workers.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::watch;
use tonic_health::ServingStatus;

use super::config::ServeConfig;
use super::dispatcher::{DispatchConfig, Dispatcher, Health, publish_model_counts};
use super::executor::Executor;
use super::grpc::{CallBoundary, GrpcApi};
use super::http::{HttpLimits, HttpState, router};
use super::info::{NetworkInfo, ServerInfo};
use super::listener::{ConnLimits, grpc_incoming, serve_http};
use super::metrics;
use super::pg_store::{self, PgStore};
use super::proto::registration_service_server::RegistrationServiceServer;
use super::registry::{PrepareTask, Registry};
use super::store::{FsStore, ModelStore};
use crate::learned::ModelBranch;
use crate::model::PrepareParams;
use crate::pipeline::{Pipeline, RegisterOptions};

/// The gRPC service name health reports on.
const SERVICE_NAME: &str = "focusreg.v1.RegistrationService";

/// Addresses actually bound (ports may have been 0).
#[derive(Debug, Clone, Copy)]
pub struct Bound {
    pub http: SocketAddr,
    pub grpc: SocketAddr,
}

/// Runs until `shutdown` resolves (or SIGTERM / Ctrl-C when it is `None`). `on_bound` is called
/// once both listeners are bound.
pub async fn serve(
    cfg: ServeConfig,
    shutdown: Option<tokio::sync::oneshot::Receiver<()>>,
    on_bound: impl FnOnce(Bound),
) -> anyhow::Result<()> {
    metrics::install();
    metrics::register_all();
    // Listen for the signals from the start, and on one future for the whole life of the
    // server: a signal during start-up or warm-up must stop it too (a listener created later
    // would not see a signal that came before it).
    let stop = shutdown_signal(shutdown);
    tokio::pin!(stop);
    let http_listener = TcpListener::bind(cfg.http_addr).await?;
    let grpc_listener = TcpListener::bind(cfg.grpc_addr).await?;
    let bound = Bound { http: http_listener.local_addr()?, grpc: grpc_listener.local_addr()? };

    let keys = Arc::new(cfg.api_keys().map_err(|e| anyhow::anyhow!("API keys: {e}"))?);
    if keys.enabled() {
        tracing::info!(
            keys = keys.len(),
            "access control on: API keys required on /v1 and the RegistrationService"
        );
    } else {
        tracing::warn!(
            "access control OFF: no API keys configured (--api-keys-file / FOCUSREG_API_KEYS); anyone who reaches the ports may upload and delete models"
        );
    }
    let tls = cfg.tls();
    let http_tls = tls.as_ref().map(|t| t.http()).transpose().map_err(|e| anyhow::anyhow!("TLS: {e:#}"))?;
    let grpc_tls = tls.as_ref().map(|t| t.grpc()).transpose().map_err(|e| anyhow::anyhow!("TLS: {e:#}"))?;
    match &tls {
        Some(t) => tracing::info!(mutual = t.client_ca.is_some(), "TLS on for gRPC and HTTP"),
        None => tracing::warn!("TLS off: traffic and API keys travel in plain text"),
    }

    let (reporter, health_service) = tonic_health::server::health_reporter();
    reporter.set_service_status("", ServingStatus::NotServing).await;
    reporter.set_service_status(SERVICE_NAME, ServingStatus::NotServing).await;

    // Blocking: the store's clients are synchronous (files, the PostgreSQL sync client).
    let (registry, tasks) = {
        let cfg = cfg.clone();
        tokio::task::spawn_blocking(move || open_registry(&cfg)).await??
    };
    let registry = Arc::new(registry);
    tracing::info!(models = registry.list().len(), resumed = tasks.len(), store = %store_name(&cfg), "registry loaded");
    publish_model_counts(&registry);
    let (pipeline, info) = load_networks(&cfg, &registry);
    let watch_stop = Arc::new(AtomicBool::new(false));
    if let Some(url) = cfg.store.as_deref() {
        let r = Arc::clone(&registry);
        pg_store::watch(
            url,
            Duration::from_millis(cfg.store_poll_ms.max(10)),
            Arc::clone(&watch_stop),
            move || match r.sync() {
                Ok(true) => publish_model_counts(&r),
                Ok(false) => {}
                Err(e) => tracing::warn!("following the shared store: {e}"),
            },
        )
        .map_err(|e| anyhow::anyhow!("following the shared store: {e}"))?;
    }
    {
        // The served models' network features: read back, or computed where missing.
        let r = Arc::clone(&registry);
        tokio::task::spawn_blocking(move || r.restore_branches());
    }
    for task in tasks {
        let r = Arc::clone(&registry);
        tokio::task::spawn_blocking(move || {
            r.complete(task);
            publish_model_counts(&r);
        });
    }
    let executor = Arc::new(Executor::start(cfg.executor()));
    let dispatcher = Arc::new(Dispatcher::new(
        registry,
        Arc::new(pipeline),
        Arc::clone(&executor),
        DispatchConfig {
            max_concurrent_requests: cfg.max_concurrent_requests,
            default_timeout: cfg.default_timeout(),
            max_scene_points: cfg.max_scene_points,
            defaults: RegisterOptions::default(),
            info,
        },
    ));

    // Health follows the dispatcher's state, for gRPC clients and the HTTP probes alike.
    let mut health_rx = dispatcher.watch_health();
    let health_task = tokio::spawn(async move {
        let mut reporter = reporter;
        loop {
            let health = *health_rx.borrow_and_update();
            let status = match health {
                Health::Serving => ServingStatus::Serving,
                Health::Starting | Health::Draining => ServingStatus::NotServing,
            };
            reporter.set_service_status("", status).await;
            reporter.set_service_status(SERVICE_NAME, status).await;
            if health == Health::Draining {
                // A `Watch` stream only ends when its service is removed from the reporter; left
                // open (load balancers keep one per backend) it would hold the graceful shutdown
                // for the whole drain bound. Watchers get NOT_SERVING, then the end of the
                // stream; a `Check` from here on answers NOT_FOUND, which is not SERVING either.
                reporter.clear_service_status("").await;
                reporter.clear_service_status(SERVICE_NAME).await;
                break;
            }
            if health_rx.changed().await.is_err() {
                break;
            }
        }
    });

    let (stop_tx, stop_rx) = watch::channel(false);
    let stopped = |mut rx: watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    // Reflection in both versions: v1, and v1alpha, which grpcio-reflection, grpcurl's
    // older releases and many tools still call.
    // Each lists the other version too (its own it adds by itself).
    let reflection_builder = |other: &'static [u8]| {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(super::proto::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(other)
    };
    let reflection = reflection_builder(tonic_reflection::pb::v1alpha::FILE_DESCRIPTOR_SET).build_v1()?;
    let reflection_v1alpha =
        reflection_builder(tonic_reflection::pb::v1::FILE_DESCRIPTOR_SET).build_v1alpha()?;
    let api = RegistrationServiceServer::new(GrpcApi {
        dispatcher: Arc::clone(&dispatcher),
        max_request_bytes: cfg.max_request_bytes,
        max_upload_bytes: cfg.max_upload_bytes,
    })
    .max_decoding_message_size(cfg.max_request_bytes)
    .max_encoding_message_size(cfg.max_request_bytes);
    let mut grpc_builder = tonic::transport::Server::builder();
    if let Some(t) = grpc_tls {
        grpc_builder = grpc_builder.tls_config(t)?;
    }
    let grpc = grpc_builder
        .add_service(health_service)
        .add_service(reflection)
        .add_service(reflection_v1alpha)
        .add_service(CallBoundary::new(api, Arc::clone(&keys), cfg.default_timeout()))
        .serve_with_incoming_shutdown(
            grpc_incoming(grpc_listener, cfg.max_connections),
            stopped(stop_rx.clone()),
        );
    let app = router(HttpState {
        dispatcher: Arc::clone(&dispatcher),
        limits: HttpLimits {
            max_request_bytes: cfg.max_request_bytes,
            max_upload_bytes: cfg.max_upload_bytes,
            read_timeout: cfg.read_timeout(),
        },
        keys: Arc::clone(&keys),
    });
    let grpc_task = tokio::spawn(grpc);
    let limits = ConnLimits { max_connections: cfg.max_connections, read_timeout: cfg.read_timeout() };
    let http_task = tokio::spawn(serve_http(http_listener, http_tls, app, limits, stopped(stop_rx.clone())));
    on_bound(bound);
    tracing::info!(http = %bound.http, grpc = %bound.grpc, workers = cfg.workers(), "listening");

    let stopped_early = tokio::select! {
        r = dispatcher.warm_up() => {
            r.map_err(|e| anyhow::anyhow!("warm-up failed: {e}"))?;
            false
        }
        _ = &mut stop => true,
    };
    if stopped_early {
        tracing::info!("shutdown requested during warm-up");
    } else {
        dispatcher.set_health(Health::Serving);
        tracing::info!("ready");
        stop.await;
    }
    tracing::info!(inflight = dispatcher.inflight(), "shutting down: draining");
    dispatcher.set_health(Health::Draining);
    let _ = stop_tx.send(true);
    let drain = Duration::from_secs(cfg.drain_timeout_s);
    let drained = tokio::time::timeout(drain, async {
        let _ = grpc_task.await;
        let _ = http_task.await;
    })
    .await;
    if drained.is_err() {
        tracing::warn!(inflight = dispatcher.inflight(), "drain timeout: exiting with requests in flight");
    }
    health_task.abort();
    watch_stop.store(true, Ordering::Relaxed);
    drop(dispatcher);
    if let Ok(e) = Arc::try_unwrap(executor) {
        tokio::task::spawn_blocking(move || e.shutdown()).await?;
    }
    tracing::info!("stopped");
    Ok(())
}

/// Loads the shipped networks the served methods can use (what `auto` may resolve to; the
/// research-only matching network is not loaded by the service), attaches their model
/// branches to the registry, and says what loaded and why not.
fn load_networks(cfg: &ServeConfig, registry: &Registry) -> (Pipeline, ServerInfo) {
    let wanted = crate::pipeline::method::Method::PRODUCT.iter().filter_map(|m| m.stages()).fold(
        crate::pipeline::Loaded::default(),
        |acc, s| crate::pipeline::Loaded {
            focus: acc.focus || s.focus.uses_network(),
            matching: acc.matching || s.matching.uses_network(),
        },
    );
    let models_dir = cfg.models_dir();
    let mut nets = Vec::new();
    let mut branches: Vec<Arc<dyn ModelBranch>> = Vec::new();
    let focus_net = load_network(
        "focusing",
        &models_dir.join("focus"),
        wanted.focus,
        |d| crate::learned::FocusNetwork::load(d, cfg.workers(), 1),
        (&mut nets, &mut branches),
    );
    let match_net = load_network(
        "matching",
        &models_dir.join("match"),
        wanted.matching,
        |d| crate::learned::MatchNetwork::load(d, cfg.workers(), 1),
        (&mut nets, &mut branches),
    );
    let ort = match crate::learned::runtime::library_status() {
        Ok(path) => path.display().to_string(),
        Err(e) => format!("not loaded: {e}"),
    };
    registry.set_branches(branches);
    let info = ServerInfo::new(nets, ort);
    tracing::info!(auto = %info.auto_method, onnx_runtime = %info.onnx_runtime, "methods resolved");
    (Pipeline::with_networks(focus_net, match_net), info)
}

/// Loads one shipped network when a served method needs it, recording what happened in `nets`
/// and its model branch in `branches`.
fn load_network<N: ModelBranch + 'static>(
    name: &str,
    dir: &std::path::Path,
    wanted: bool,
    load: impl FnOnce(&std::path::Path) -> Result<N, crate::learned::LearnedError>,
    (nets, branches): (&mut Vec<NetworkInfo>, &mut Vec<Arc<dyn ModelBranch>>),
) -> Option<Arc<N>> {
    let mut info = NetworkInfo {
        name: name.into(),
        loaded: false,
        id: None,
        dir: dir.display().to_string(),
        error: None,
    };
    let net = if !wanted {
        info.error =
            Some("not needed: no served method uses it (focusreg bench runs the research ones)".into());
        None
    } else {
        match load(dir) {
            Ok(net) => {
                let net = Arc::new(net);
                tracing::info!(network = %net.network_id(), dir = %dir.display(), "learned {name} loaded");
                info.loaded = true;
                info.id = Some(net.network_id().to_string());
                branches.push(Arc::clone(&net) as Arc<dyn ModelBranch>);
                Some(net)
            }
            Err(e) => {
                tracing::warn!(error = %e, "learned {name} unavailable; auto runs without it");
                info.error = Some(e.to_string());
                None
            }
        }
    };
    nets.push(info);
    net
}

/// The store `cfg` names (PostgreSQL, or the data directory) and the registry over it.
fn open_registry(cfg: &ServeConfig) -> anyhow::Result<(Registry, Vec<PrepareTask>)> {
    let store: Arc<dyn ModelStore> = match cfg.store.as_deref() {
        Some(url) if pg_store::is_postgres_url(url) => {
            Arc::new(PgStore::open(url).map_err(|e| anyhow::anyhow!("opening the shared store: {e}"))?)
        }
        Some(other) => anyhow::bail!("--store {other:?}: only postgres:// URLs are supported"),
        None => Arc::new(
            FsStore::open(&cfg.data_dir).map_err(|e| anyhow::anyhow!("opening the data directory: {e}"))?,
        ),
    };
    Registry::open(store, cfg.registry_limits(), PrepareParams::default())
        .map_err(|e| anyhow::anyhow!("loading the registry: {e}"))
}

/// The store for logs, without a password.
fn store_name(cfg: &ServeConfig) -> String {
    match cfg.store.as_deref() {
        Some(url) => match (url.find("://"), url.rfind('@')) {
            (Some(s), Some(at)) if at > s => format!("{}***{}", &url[..s + 3], &url[at..]),
            _ => url.to_string(),
        },
        None => cfg.data_dir.display().to_string(),
    }
}

/// Resolves on the given channel, or on SIGTERM / Ctrl-C. The signal handlers are installed
/// when this is called, not when the future is first polled.
fn shutdown_signal(rx: Option<tokio::sync::oneshot::Receiver<()>>) -> impl Future<Output = ()> {
    #[cfg(unix)]
    let (term, int) = {
        use tokio::signal::unix::{SignalKind, signal};
        (signal(SignalKind::terminate()).ok(), signal(SignalKind::interrupt()).ok())
    };
    async move {
        #[cfg(unix)]
        let (term, ctrl_c) = (recv_or_pending(term), recv_or_pending(int));
        #[cfg(not(unix))]
        let (term, ctrl_c) = (std::future::pending::<()>(), async {
            let _ = tokio::signal::ctrl_c().await;
        });
        let chan = async {
            match rx {
                Some(rx) => {
                    let _ = rx.await;
                }
                None => std::future::pending::<()>().await,
            }
        };
        tokio::select! {
            _ = ctrl_c => {}
            _ = term => {}
            _ = chan => {}
        }
    }
}

#[cfg(unix)]
async fn recv_or_pending(s: Option<tokio::signal::unix::Signal>) {
    match s {
        Some(mut s) => {
            s.recv().await;
        }
        None => std::future::pending::<()>().await,
    }
}
