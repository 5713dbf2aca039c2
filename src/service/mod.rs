//! The registration service: gRPC and HTTP adapters over one dispatcher.

pub mod error;
pub mod proto;
pub mod registry;
pub mod store;
