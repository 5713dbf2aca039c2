//! The registration service: gRPC and HTTP adapters over one dispatcher.
//!
//! ```text
//! grpc.rs / http/     protocol adapters: decode, call the dispatcher, encode (their one access,
//!                     deadline and metrics layer each)
//! convert.rs          every conversion between protocol types and the dispatcher's
//! dispatcher.rs       admission, deadlines, registry calls, staged registration
//! executor.rs         the worker pool: two lanes (scene, match), typed jobs, job hygiene
//! registry.rs         models: versions, background preparation, snapshot swap
//! cameras.rs          named cameras: stored calibration a request names with camera=ID
//! store.rs            where models persist (local data directory)
//! pg_store.rs         the store shared by many replicas (PostgreSQL, pooled, TLS, LISTEN/NOTIFY)
//! listener.rs         accept loops: connection caps, read timeouts, TLS handshakes
//! info.rs             what the server runs (GET /v1/info, GetInfo)
//! error.rs            the one error type and its HTTP / gRPC mapping
//! ```

pub mod auth;
pub mod cameras;
pub mod config;
pub mod convert;
pub mod dispatcher;
pub mod error;
pub mod executor;
pub mod faults;
pub mod grpc;
pub mod http;
pub mod info;
pub mod listener;
pub mod metrics;
pub mod pg_store;
pub mod proto;
pub mod registry;
pub mod scene_input;
pub mod server;
pub mod store;
pub mod tls;
