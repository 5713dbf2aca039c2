//! `focusreg serve`: the gRPC + HTTP registration service.

use focusreg::service::config::ServeConfig;
use focusreg::service::server::serve;

pub fn run(cfg: ServeConfig) -> anyhow::Result<()> {
    // The async threads only move bytes; compute runs on the service's own worker threads.
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    rt.block_on(serve(cfg, None, |b| {
        // One parseable line on stdout, so scripts and tests started on port 0 find the ports.
        println!("focusreg listening http={} grpc={}", b.http, b.grpc);
    }))
}
