//! TLS and mutual TLS against the real binary, with certificates made at test time (a CA, a
//! server certificate for localhost / 127.0.0.1, a client certificate of that CA and one of
//! another CA): plain text is refused on both ports, TLS works, and with `--tls-client-ca` a
//! client without a certificate of that CA is refused while one with it is served.

mod common;

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::*;
use focusreg::service::proto::registration_service_client::RegistrationServiceClient;
use focusreg::service::proto::{self};
use rcgen::{BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair};
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer, ServerName};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};

/// PEM files of one test PKI.
struct Pki {
    ca: String,
    server_cert: String,
    server_key: String,
    client_cert: String,
    client_key: String,
    /// A client certificate of an unrelated CA.
    rogue_cert: String,
    rogue_key: String,
}

fn ca(name: &str) -> (rcgen::Certificate, KeyPair) {
    let key = KeyPair::generate().unwrap();
    let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
    p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    p.distinguished_name.push(DnType::CommonName, name);
    (p.self_signed(&key).unwrap(), key)
}

fn leaf(
    sans: &[&str],
    usage: ExtendedKeyUsagePurpose,
    issuer: &(rcgen::Certificate, KeyPair),
) -> (String, String) {
    let key = KeyPair::generate().unwrap();
    let mut p = CertificateParams::new(sans.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap();
    p.distinguished_name.push(DnType::CommonName, sans[0]);
    p.extended_key_usages = vec![usage];
    (p.signed_by(&key, &issuer.0, &issuer.1).unwrap().pem(), key.serialize_pem())
}

fn pki() -> Pki {
    let root = ca("focusreg test CA");
    let other = ca("somebody else's CA");
    let (server_cert, server_key) =
        leaf(&["localhost", "127.0.0.1"], ExtendedKeyUsagePurpose::ServerAuth, &root);
    let (client_cert, client_key) = leaf(&["cell-controller-1"], ExtendedKeyUsagePurpose::ClientAuth, &root);
    let (rogue_cert, rogue_key) = leaf(&["intruder"], ExtendedKeyUsagePurpose::ClientAuth, &other);
    Pki { ca: root.0.pem(), server_cert, server_key, client_cert, client_key, rogue_cert, rogue_key }
}

/// A PKI whose CA did not sign the server's certificate.
fn pki_with_other_ca() -> Pki {
    pki()
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p.to_string_lossy().into_owned()
}

fn rustls_client(pki: &Pki, identity: Option<(&str, &str)>) -> Arc<rustls::ClientConfig> {
    let mut roots = rustls::RootCertStore::empty();
    for c in CertificateDer::pem_slice_iter(pki.ca.as_bytes()) {
        roots.add(c.unwrap()).unwrap();
    }
    let b = rustls::ClientConfig::builder_with_provider(Arc::new(focusreg::service::tls::ring_provider()))
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots);
    Arc::new(match identity {
        None => b.with_no_client_auth(),
        Some((cert, key)) => b
            .with_client_auth_cert(
                CertificateDer::pem_slice_iter(cert.as_bytes()).map(|c| c.unwrap()).collect(),
                PrivateKeyDer::from_pem_slice(key.as_bytes()).unwrap(),
            )
            .unwrap(),
    })
}

/// One HTTPS GET; the status, or why there was none.
async fn https_get(addr: SocketAddr, path: &str, cfg: Arc<rustls::ClientConfig>) -> Result<u16, String> {
    let tcp = tokio::net::TcpStream::connect(addr).await.map_err(|e| e.to_string())?;
    let connector = tokio_rustls::TlsConnector::from(cfg);
    let name = ServerName::try_from("localhost").unwrap();
    let mut tls = tokio::time::timeout(Duration::from_secs(10), connector.connect(name, tcp))
        .await
        .map_err(|_| "handshake timeout".to_string())?
        .map_err(|e| format!("handshake: {e}"))?;
    let req = format!("GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n");
    tls.write_all(req.as_bytes()).await.map_err(|e| format!("write: {e}"))?;
    let mut raw = Vec::new();
    let read = tokio::time::timeout(Duration::from_secs(10), tls.read_to_end(&mut raw)).await;
    match read {
        Err(_) => return Err("read timeout".into()),
        // A peer that closes without close_notify still sent its answer.
        Ok(Err(e)) if raw.is_empty() => return Err(format!("read: {e}")),
        Ok(_) => {}
    }
    let text = String::from_utf8_lossy(&raw);
    text.split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| format!("no status in {text:?}"))
}

async fn grpc_client(
    addr: SocketAddr,
    pki: &Pki,
    identity: Option<(&str, &str)>,
) -> Result<RegistrationServiceClient<Channel>, String> {
    let mut tls =
        ClientTlsConfig::new().ca_certificate(Certificate::from_pem(&pki.ca)).domain_name("localhost");
    if let Some((cert, key)) = identity {
        tls = tls.identity(Identity::from_pem(cert, key));
    }
    let channel = Channel::from_shared(format!("https://{addr}"))
        .unwrap()
        .tls_config(tls)
        .map_err(|e| e.to_string())?
        .connect_timeout(Duration::from_secs(10))
        .connect()
        .await
        .map_err(|e| format!("{e:?}"))?;
    Ok(RegistrationServiceClient::new(channel))
}

async fn list(c: Result<RegistrationServiceClient<Channel>, String>) -> Result<usize, String> {
    let mut c = c?;
    c.list_models(proto::ListModelsRequest {})
        .await
        .map(|r| r.into_inner().models.len())
        .map_err(|e| e.to_string())
}

/// `focusreg client --tls-ca CA [extra] list` against the server's gRPC port, by name.
fn cli_list(server: &Server, ca: &str, extra: &[&str]) -> std::process::Output {
    let url = format!("https://localhost:{}", server.grpc.port());
    std::process::Command::new(BIN)
        .args(["client", "--server", &url, "--tls-ca", ca])
        .args(extra)
        .arg("list")
        .output()
        .unwrap()
}

async fn wait_https_ready(addr: SocketAddr, cfg: Arc<rustls::ClientConfig>, server: &Server) {
    let t0 = Instant::now();
    while https_get(addr, "/readyz", Arc::clone(&cfg)).await != Ok(200) {
        assert!(t0.elapsed() < READY_TIMEOUT, "not ready over HTTPS\n{}", server.logs());
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

#[test]
fn tls_serves_https_and_grpcs_and_refuses_plain_text() {
    let tmp = tempfile::tempdir().unwrap();
    let pki = pki();
    let cert = write(tmp.path(), "server.pem", &pki.server_cert);
    let key = write(tmp.path(), "server.key", &pki.server_key);
    let ca = write(tmp.path(), "ca.pem", &pki.ca);
    let server = Server::start(&tmp.path().join("data"), &["--tls-cert", &cert, "--tls-key", &key]);
    let rt = runtime();
    rt.block_on(async {
        let cfg = rustls_client(&pki, None);
        wait_https_ready(server.http, Arc::clone(&cfg), &server).await;
        assert_eq!(https_get(server.http, "/v1/models", Arc::clone(&cfg)).await, Ok(200));
        // Plain HTTP to the TLS port gets no HTTP answer.
        assert!(http_get(server.http, "/readyz").is_err(), "plain HTTP was answered");
        // A client that does not trust the server's CA refuses it.
        let other = pki_with_other_ca();
        let stranger = https_get(server.http, "/readyz", rustls_client(&other, None)).await;
        assert!(stranger.is_err(), "a client trusting another CA accepted the server: {stranger:?}");
        // gRPC over TLS works; plain-text gRPC fails.
        assert_eq!(list(grpc_client(server.grpc, &pki, None).await).await, Ok(0));
        let plain = async {
            let mut c = RegistrationServiceClient::new(
                Channel::from_shared(format!("http://{}", server.grpc))
                    .unwrap()
                    .connect()
                    .await
                    .map_err(|e| e.to_string())?,
            );
            c.list_models(proto::ListModelsRequest {}).await.map(|_| ()).map_err(|e| e.to_string())
        };
        assert!(
            tokio::time::timeout(Duration::from_secs(20), plain).await.expect("plain gRPC hangs").is_err()
        );
    });
    // The CLI client connects with --tls-ca.
    let out = cli_list(&server, &ca, &[]);
    assert!(out.status.success(), "{out:?}\n{}", server.logs());
    assert_eq!(String::from_utf8_lossy(&out.stdout).trim(), "[]");
}

#[test]
fn mutual_tls_requires_a_client_certificate_of_the_ca() {
    let tmp = tempfile::tempdir().unwrap();
    let pki = pki();
    let cert = write(tmp.path(), "server.pem", &pki.server_cert);
    let key = write(tmp.path(), "server.key", &pki.server_key);
    let ca = write(tmp.path(), "ca.pem", &pki.ca);
    let client_cert = write(tmp.path(), "client.pem", &pki.client_cert);
    let client_key = write(tmp.path(), "client.key", &pki.client_key);
    let server = Server::start(
        &tmp.path().join("data"),
        &["--tls-cert", &cert, "--tls-key", &key, "--tls-client-ca", &ca],
    );
    let rt = runtime();
    rt.block_on(async {
        let with_cert = rustls_client(&pki, Some((&pki.client_cert, &pki.client_key)));
        wait_https_ready(server.http, Arc::clone(&with_cert), &server).await;
        // HTTP: with the certificate served, without it or with another CA's refused.
        assert_eq!(https_get(server.http, "/v1/models", Arc::clone(&with_cert)).await, Ok(200));
        let without = https_get(server.http, "/v1/models", rustls_client(&pki, None)).await;
        assert!(without.is_err(), "served without a client certificate: {without:?}");
        let rogue = https_get(
            server.http,
            "/v1/models",
            rustls_client(&pki, Some((&pki.rogue_cert, &pki.rogue_key))),
        )
        .await;
        assert!(rogue.is_err(), "served with another CA's certificate: {rogue:?}");
        // gRPC: the same.
        let id = Some((pki.client_cert.as_str(), pki.client_key.as_str()));
        assert_eq!(list(grpc_client(server.grpc, &pki, id).await).await, Ok(0));
        let without = list(grpc_client(server.grpc, &pki, None).await).await;
        assert!(without.is_err(), "gRPC served without a client certificate");
        let rogue = list(grpc_client(server.grpc, &pki, Some((&pki.rogue_cert, &pki.rogue_key))).await).await;
        assert!(rogue.is_err(), "gRPC served with another CA's certificate");
    });
    // The CLI client with its certificate.
    let out = cli_list(&server, &ca, &["--tls-client-cert", &client_cert, "--tls-client-key", &client_key]);
    assert!(out.status.success(), "{out:?}");
    let out = cli_list(&server, &ca, &[]);
    assert!(!out.status.success(), "the CLI without a client certificate was served");
}
