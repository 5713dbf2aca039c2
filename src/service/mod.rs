//! The registration service: gRPC and HTTP adapters over one dispatcher.
//!
//! ```text
//! grpc.rs / http.rs   protocol adapters: decode, call the dispatcher, encode
//! dispatcher.rs       admission, deadlines, registry calls, staged registration
//! scheduler.rs        scene and match queues, dynamic batchers, worker threads
//! registry.rs         models: versions, background preparation, atomic swap
//! store.rs            where models persist (local data directory)
//! viewer.rs           the web viewer at /ui (embedded page, three.js) and its point endpoints
//! pg_store.rs         the store shared by many replicas (PostgreSQL, LISTEN/NOTIFY)
//! ```

pub mod auth;
pub mod config;
pub mod dispatcher;
pub mod error;
pub mod faults;
pub mod grpc;
pub mod http;
pub mod metrics;
pub mod pg_store;
pub mod proto;
pub mod registry;
pub mod scene_input;
pub mod scheduler;
pub mod server;
pub mod store;
pub mod tls;
pub mod viewer;
