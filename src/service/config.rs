//! The service configuration: one struct, every field a command-line flag and an environment
//! variable (`focusreg serve --help` is the reference; the README has the table).

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;

use super::auth::ApiKeys;
use super::executor::ExecutorConfig;
use super::registry::RegistryLimits;
use super::tls::TlsFiles;

/// `focusreg serve` settings.
#[derive(Args, Debug, Clone)]
pub struct ServeConfig {
    /// HTTP listen address (models upload, REST registration, health, metrics, OpenAPI).
    #[arg(long, env = "FOCUSREG_HTTP_ADDR", default_value = "127.0.0.1:8080")]
    pub http_addr: SocketAddr,
    /// gRPC listen address (RegistrationService, grpc.health.v1, reflection).
    #[arg(long, env = "FOCUSREG_GRPC_ADDR", default_value = "127.0.0.1:50051")]
    pub grpc_addr: SocketAddr,
    /// Data directory of the model registry (created if missing).
    #[arg(long, env = "FOCUSREG_DATA_DIR", default_value = "./data")]
    pub data_dir: PathBuf,
    /// Model store shared by several replicas: `postgres://user:password@host/db` (the data
    /// directory is then unused for models). Default: the local data directory.
    #[arg(long, env = "FOCUSREG_STORE")]
    pub store: Option<String>,
    /// With a shared store, how often the registry re-reads it in case a change notification
    /// was lost: the bound on how late another replica's upload or delete is seen here.
    #[arg(long, env = "FOCUSREG_STORE_POLL_MS", default_value_t = 1000)]
    pub store_poll_ms: u64,
    /// Worker threads running the pipeline stages (default: the number of cores). Each runs
    /// one job at a time on one core, its parallel loops included.
    #[arg(long, env = "FOCUSREG_WORKERS")]
    pub workers: Option<usize>,
    /// Folder of the shipped networks (`focus/` inside it); default: `models/` here, beside
    /// the executable, or in the checkout it was built in. Without them `auto` runs the
    /// geometric pipeline (GET /v1/info says which).
    #[arg(long, env = "FOCUSREG_MODELS_DIR")]
    pub models_dir: Option<std::path::PathBuf>,
    /// Requests in flight at once; beyond it requests are refused with 429 / RESOURCE_EXHAUSTED.
    #[arg(long, env = "FOCUSREG_MAX_CONCURRENT_REQUESTS", default_value_t = 32)]
    pub max_concurrent_requests: usize,
    /// Items waiting per queue beyond which new work is refused (overload).
    #[arg(long, env = "FOCUSREG_MAX_QUEUE_LEN", default_value_t = 1024)]
    pub max_queue_len: usize,
    /// Open connections per listener; further clients wait in the kernel's backlog.
    #[arg(long, env = "FOCUSREG_MAX_CONNECTIONS", default_value_t = 256)]
    pub max_connections: usize,
    /// Seconds a client may take to send a request's headers, and again its body (HTTP).
    #[arg(long, env = "FOCUSREG_READ_TIMEOUT_S", default_value_t = 30)]
    pub read_timeout_s: u64,
    /// Deadline of a request that sets none (gRPC `grpc-timeout`, HTTP `x-request-timeout-ms`).
    #[arg(long, env = "FOCUSREG_DEFAULT_TIMEOUT_MS", default_value_t = 30_000)]
    pub default_timeout_ms: u64,
    /// Largest scene accepted, in points.
    #[arg(long, env = "FOCUSREG_MAX_SCENE_POINTS", default_value_t = 4_000_000)]
    pub max_scene_points: usize,
    /// Largest request body / gRPC message / streamed scene, in bytes (64 MiB holds a
    /// 4-megapixel scene as packed float32 xyz).
    #[arg(long, env = "FOCUSREG_MAX_REQUEST_BYTES", default_value_t = 64 << 20)]
    pub max_request_bytes: usize,
    /// Largest model upload, in bytes.
    #[arg(long, env = "FOCUSREG_MAX_UPLOAD_BYTES", default_value_t = 128 << 20)]
    pub max_upload_bytes: usize,
    /// Most vertices (points) of an uploaded model.
    #[arg(long, env = "FOCUSREG_MAX_MODEL_VERTICES", default_value_t = 5_000_000)]
    pub max_model_vertices: usize,
    /// Most faces of an uploaded model.
    #[arg(long, env = "FOCUSREG_MAX_MODEL_FACES", default_value_t = 5_000_000)]
    pub max_model_faces: usize,
    /// Most models in the registry.
    #[arg(long, env = "FOCUSREG_MAX_MODELS", default_value_t = 1000)]
    pub max_models: usize,
    /// On shutdown, how long requests in flight may finish before the process exits.
    #[arg(long, env = "FOCUSREG_DRAIN_TIMEOUT_S", default_value_t = 20)]
    pub drain_timeout_s: u64,
    /// Log as JSON lines instead of text.
    #[arg(long, env = "FOCUSREG_LOG_JSON")]
    pub log_json: bool,
    /// API keys, one `role:key` per line (roles `admin`, `client`; `#` comments). With no key
    /// configured here or in `FOCUSREG_API_KEYS`, access control is off.
    #[arg(long, env = "FOCUSREG_API_KEYS_FILE")]
    pub api_keys_file: Option<PathBuf>,
    /// API keys as `role:key` entries separated by commas (prefer the environment variable:
    /// a flag shows in the process list).
    #[arg(long, env = "FOCUSREG_API_KEYS", hide_env_values = true)]
    pub api_keys: Option<String>,
    /// TLS certificate chain (PEM) of both listeners; with `--tls-key`, turns TLS on.
    #[arg(long, env = "FOCUSREG_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// TLS private key (PEM, PKCS#8 / PKCS#1 / SEC1).
    #[arg(long, env = "FOCUSREG_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// CA certificate (PEM) of client certificates: mutual TLS, clients without a certificate
    /// signed by it are refused during the handshake (gRPC and HTTP).
    #[arg(long, env = "FOCUSREG_TLS_CLIENT_CA", requires = "tls_cert")]
    pub tls_client_ca: Option<PathBuf>,
}

impl ServeConfig {
    pub fn workers(&self) -> usize {
        self.workers.unwrap_or_else(|| std::thread::available_parallelism().map_or(2, |n| n.get()))
    }

    pub fn executor(&self) -> ExecutorConfig {
        ExecutorConfig { workers: self.workers(), max_queue_len: self.max_queue_len }
    }

    /// The folder of the shipped networks.
    pub fn models_dir(&self) -> PathBuf {
        self.models_dir.clone().unwrap_or_else(crate::learned::runtime::default_models_dir)
    }

    pub fn read_timeout(&self) -> Duration {
        Duration::from_secs(self.read_timeout_s.max(1))
    }

    pub fn registry_limits(&self) -> RegistryLimits {
        RegistryLimits {
            max_models: self.max_models,
            max_upload_bytes: self.max_upload_bytes,
            max_vertices: self.max_model_vertices,
            max_faces: self.max_model_faces,
        }
    }

    /// The configured API keys (empty: access control off).
    pub fn api_keys(&self) -> Result<ApiKeys, String> {
        ApiKeys::load(self.api_keys_file.as_deref(), self.api_keys.as_deref())
    }

    /// The TLS files, when TLS is on.
    pub fn tls(&self) -> Option<TlsFiles> {
        Some(TlsFiles {
            cert: self.tls_cert.clone()?,
            key: self.tls_key.clone()?,
            client_ca: self.tls_client_ca.clone(),
        })
    }

    pub fn default_timeout(&self) -> Duration {
        Duration::from_millis(self.default_timeout_ms)
    }
}
