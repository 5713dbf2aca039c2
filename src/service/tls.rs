//! TLS for both listeners (rustls, ring provider), from PEM files: `--tls-cert` (chain),
//! `--tls-key`, and optionally `--tls-client-ca`, which turns on mutual TLS: a client must then
//! present a certificate signed by that CA (for cell controllers), on gRPC and HTTP alike.
//!
//! gRPC uses tonic's own acceptor; HTTP's accept loop ([`super::listener`]) runs each
//! handshake in its connection's task (bounded in time), so a slow or silent client never
//! holds up the loop.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use rustls::server::WebPkiClientVerifier;
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};

/// How long a client may take to finish its TLS handshake.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// The certificate files of a TLS-enabled server.
#[derive(Debug, Clone)]
pub struct TlsFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
    /// CA of the client certificates; `None`: clients are not asked for one.
    pub client_ca: Option<PathBuf>,
}

fn read(path: &Path) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("reading {}", path.display()))
}

impl TlsFiles {
    /// tonic's server configuration.
    pub fn grpc(&self) -> anyhow::Result<tonic::transport::ServerTlsConfig> {
        let identity = tonic::transport::Identity::from_pem(read(&self.cert)?, read(&self.key)?);
        let mut cfg = tonic::transport::ServerTlsConfig::new().identity(identity).timeout(HANDSHAKE_TIMEOUT);
        if let Some(ca) = &self.client_ca {
            cfg = cfg.client_ca_root(tonic::transport::Certificate::from_pem(read(ca)?));
        }
        Ok(cfg)
    }

    /// rustls' server configuration of the HTTP listener (HTTP/1.1 and h2 by ALPN).
    pub fn http(&self) -> anyhow::Result<Arc<rustls::ServerConfig>> {
        let certs = CertificateDer::pem_slice_iter(&read(&self.cert)?)
            .collect::<Result<Vec<_>, _>>()
            .with_context(|| format!("parsing {}", self.cert.display()))?;
        anyhow::ensure!(!certs.is_empty(), "{}: no certificate", self.cert.display());
        let key = PrivateKeyDer::from_pem_slice(&read(&self.key)?)
            .with_context(|| format!("parsing {}", self.key.display()))?;
        let provider = Arc::new(ring_provider());
        let builder = rustls::ServerConfig::builder_with_provider(Arc::clone(&provider))
            .with_safe_default_protocol_versions()?;
        let builder = match &self.client_ca {
            None => builder.with_no_client_auth(),
            Some(ca) => {
                let mut roots = rustls::RootCertStore::empty();
                for c in CertificateDer::pem_slice_iter(&read(ca)?) {
                    roots.add(c.with_context(|| format!("parsing {}", ca.display()))?)?;
                }
                let verifier =
                    WebPkiClientVerifier::builder_with_provider(Arc::new(roots), provider).build()?;
                builder.with_client_cert_verifier(verifier)
            }
        };
        let mut cfg = builder.with_single_cert(certs, key)?;
        cfg.alpn_protocols = vec![b"h2".to_vec(), b"http/1.1".to_vec()];
        Ok(Arc::new(cfg))
    }
}

/// rustls' ring crypto provider, the one tonic's `tls-ring` uses too. rustls 0.23.48 deprecates
/// it for lacking post-quantum key exchange; the alternative (aws-lc-rs) needs cmake and a
/// larger C toolchain on every build machine, so ring stays until that is worth it.
#[allow(deprecated)]
pub fn ring_provider() -> rustls::crypto::CryptoProvider {
    rustls::crypto::ring::default_provider()
}
