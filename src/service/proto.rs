//! Generated gRPC types of `proto/focusreg/v1/registration.proto`.
#![allow(clippy::all, missing_docs)]

tonic::include_proto!("focusreg.v1");

/// Encoded descriptor set, served by gRPC reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/focusreg_descriptor.bin"));
