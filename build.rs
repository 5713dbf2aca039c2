//! Compiles `proto/` with protox (pure Rust: no protoc on the build machine) and keeps the
//! encoded descriptor set for gRPC server reflection.

use std::path::PathBuf;

use prost::Message;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let proto = "proto/focusreg/v1/registration.proto";
    println!("cargo:rerun-if-changed={proto}");
    let fds = protox::compile([proto], ["proto"])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(out.join("focusreg_descriptor.bin"), fds.encode_to_vec())?;
    // Scene and file payloads as `bytes::Bytes`: no copy between the decoder and the workers.
    tonic_prost_build::configure().build_server(true).build_client(true).bytes(".").compile_fds(fds)?;
    Ok(())
}
