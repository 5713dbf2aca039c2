//! The model store shared by many replicas: PostgreSQL (`--store postgres://...`).
//!
//! Two tables hold what the data directory holds for one replica:
//!
//! ```text
//! focusreg_models          id, current_version
//! focusreg_model_versions  id, version, state, meta (VersionMeta as JSON), source (the upload),
//!                          features (the prepared model, written by the replica that prepared it)
//! ```
//!
//! Every write that changes what a replica serves (a new version, a state change, a new current
//! version, a delete) sends `NOTIFY focusreg_models, '<id>'` in its transaction, so the others
//! learn of it when it commits; [`watch`] listens for it, with a periodic poll as the fallback
//! for a lost notification or connection. The replica that received an upload computes and
//! stores its features; the others load them rather than computing them again.
//! `focusreg_model_extras` holds what the networks computed from a version, `focusreg_cameras`
//! the named cameras (read on every use, so a recalibration reaches every replica at once).
//!
//! Connections come from a pool (r2d2), so the registry's store calls from several blocking
//! threads do not queue behind one connection, and go over TLS as the URL's `sslmode` says,
//! with libpq's meaning: `disable` plain text; `prefer` (the default) TLS when the server
//! offers it and `require` TLS always, both without certificate verification (encryption
//! against passive listeners, as libpq does); `verify-full` TLS with the server's certificate
//! checked against `sslrootcert=PATH` and its host name.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use postgres::error::SqlState;
use postgres::fallible_iterator::FallibleIterator;
use postgres::{Client, Config};
use r2d2_postgres::PostgresConnectionManager;
use tokio_postgres_rustls::MakeRustlsConnect;

use super::store::{ModelStore, StoreError, StoredModel, StoredState, VersionMeta, verify_source};

/// The notification channel.
pub const CHANNEL: &str = "focusreg_models";

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS focusreg_models (
    id TEXT PRIMARY KEY,
    current_version BIGINT
);
CREATE TABLE IF NOT EXISTS focusreg_model_versions (
    id TEXT NOT NULL REFERENCES focusreg_models (id) ON DELETE CASCADE,
    version BIGINT NOT NULL,
    state TEXT NOT NULL,
    meta TEXT NOT NULL,
    source BYTEA NOT NULL,
    features BYTEA,
    PRIMARY KEY (id, version)
);
CREATE TABLE IF NOT EXISTS focusreg_model_extras (
    id TEXT NOT NULL,
    version BIGINT NOT NULL,
    name TEXT NOT NULL,
    bytes BYTEA NOT NULL,
    PRIMARY KEY (id, version, name),
    FOREIGN KEY (id, version) REFERENCES focusreg_model_versions (id, version) ON DELETE CASCADE
);
CREATE TABLE IF NOT EXISTS focusreg_cameras (
    id TEXT PRIMARY KEY,
    record BYTEA NOT NULL
);";

/// Serialises schema creation among replicas starting together (an arbitrary constant).
const SCHEMA_LOCK: i64 = 0x666f_6375_7372_6567;

/// Connections the pool keeps open at most: one per blocking store call in flight is plenty
/// (uploads, preparations, syncs and deletes of one replica).
const POOL_SIZE: u32 = 4;

/// A PostgreSQL-backed [`ModelStore`] over a connection pool; broken connections are
/// replaced by the pool.
pub struct PgStore {
    pool: r2d2::Pool<PostgresConnectionManager<MakeRustlsConnect>>,
}

fn db(e: postgres::Error) -> StoreError {
    if e.code() == Some(&SqlState::UNIQUE_VIOLATION) {
        return StoreError::Conflict(format!("another replica stored this version first: {e}"));
    }
    StoreError::Backend(format!(
        "postgres: {}",
        e.as_db_error().map_or_else(|| e.to_string(), |d| d.to_string())
    ))
}

fn state_name(s: &StoredState) -> &'static str {
    match s {
        StoredState::Pending => "pending",
        StoredState::Ready => "ready",
        StoredState::Failed { .. } => "failed",
    }
}

/// A URL names a PostgreSQL store.
pub fn is_postgres_url(s: &str) -> bool {
    s.starts_with("postgres://") || s.starts_with("postgresql://")
}

/// A store URL with `sslmode` and `sslrootcert` taken apart: tokio-postgres knows `disable`,
/// `prefer` and `require` only, and no `sslrootcert`.
pub struct PgUrl {
    pub config: Config,
    pub tls: MakeRustlsConnect,
}

/// Parses a `postgres://` URL and builds the TLS connector its `sslmode` asks for.
pub fn parse_url(url: &str) -> Result<PgUrl, StoreError> {
    let bad = |m: String| StoreError::Backend(format!("store URL: {m}"));
    let (base, query) = url.split_once('?').unwrap_or((url, ""));
    let (mut mode, mut root) = ("prefer".to_string(), None::<String>);
    let mut kept = Vec::new();
    for kv in query.split('&').filter(|s| !s.is_empty()) {
        match kv.split_once('=') {
            Some(("sslmode", v)) => mode = v.to_string(),
            Some(("sslrootcert", v)) => root = Some(v.to_string()),
            _ => kept.push(kv),
        }
    }
    let pg_mode = match mode.as_str() {
        "disable" | "prefer" | "require" => mode.as_str(),
        "verify-full" => "require",
        other => {
            return Err(bad(format!(
                "sslmode={other} is not supported (disable, prefer, require, verify-full)"
            )));
        }
    };
    kept.push(match pg_mode {
        "disable" => "sslmode=disable",
        "prefer" => "sslmode=prefer",
        _ => "sslmode=require",
    });
    let config: Config = format!("{base}?{}", kept.join("&")).parse().map_err(|e| bad(format!("{e}")))?;
    let provider = Arc::new(super::tls::ring_provider());
    let builder = rustls::ClientConfig::builder_with_provider(Arc::clone(&provider))
        .with_safe_default_protocol_versions()
        .map_err(|e| bad(e.to_string()))?;
    let client = if mode == "verify-full" {
        let path = root.ok_or_else(|| bad("sslmode=verify-full needs sslrootcert=PATH".into()))?;
        let pem = std::fs::read(&path).map_err(|e| bad(format!("sslrootcert {path}: {e}")))?;
        let mut roots = rustls::RootCertStore::empty();
        for cert in rustls_pki_types::pem::PemObject::pem_slice_iter(&pem) {
            let cert: rustls_pki_types::CertificateDer =
                cert.map_err(|e| bad(format!("sslrootcert {path}: {e}")))?;
            roots.add(cert).map_err(|e| bad(format!("sslrootcert {path}: {e}")))?;
        }
        builder.with_root_certificates(roots).with_no_client_auth()
    } else {
        builder
            .dangerous()
            .with_custom_certificate_verifier(Arc::new(EncryptOnly(provider)))
            .with_no_client_auth()
    };
    Ok(PgUrl { config, tls: MakeRustlsConnect::new(client) })
}

/// libpq's `prefer` / `require`: the channel is encrypted, the certificate not checked.
#[derive(Debug)]
struct EncryptOnly(Arc<rustls::crypto::CryptoProvider>);

impl rustls::client::danger::ServerCertVerifier for EncryptOnly {
    fn verify_server_cert(
        &self,
        _end_entity: &rustls_pki_types::CertificateDer<'_>,
        _intermediates: &[rustls_pki_types::CertificateDer<'_>],
        _server_name: &rustls_pki_types::ServerName<'_>,
        _ocsp_response: &[u8],
        _now: rustls_pki_types::UnixTime,
    ) -> Result<rustls::client::danger::ServerCertVerified, rustls::Error> {
        Ok(rustls::client::danger::ServerCertVerified::assertion())
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &rustls_pki_types::CertificateDer<'_>,
        dss: &rustls::DigitallySignedStruct,
    ) -> Result<rustls::client::danger::HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls12_signature(message, cert, dss, &self.0.signature_verification_algorithms)
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &rustls_pki_types::CertificateDer<'_>,
        dss: &rustls::DigitallySignedStruct,
    ) -> Result<rustls::client::danger::HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls13_signature(message, cert, dss, &self.0.signature_verification_algorithms)
    }

    fn supported_verify_schemes(&self) -> Vec<rustls::SignatureScheme> {
        self.0.signature_verification_algorithms.supported_schemes()
    }
}

impl PgStore {
    /// Connects and creates the tables if they are missing.
    pub fn open(url: &str) -> Result<Self, StoreError> {
        let PgUrl { config, tls } = parse_url(url)?;
        let pool = r2d2::Pool::builder()
            .max_size(POOL_SIZE)
            .min_idle(Some(1))
            .connection_timeout(Duration::from_secs(10))
            .build(PostgresConnectionManager::new(config, tls))
            .map_err(|e| StoreError::Backend(format!("postgres: {e}")))?;
        let store = Self { pool };
        store.with(|c| {
            let mut tx = c.transaction()?;
            tx.execute("SELECT pg_advisory_xact_lock($1)", &[&SCHEMA_LOCK])?;
            // Quiet about tables that already exist (every start but the first).
            tx.batch_execute("SET LOCAL client_min_messages = warning")?;
            tx.batch_execute(SCHEMA)?;
            tx.commit()
        })?;
        Ok(store)
    }

    /// Runs `f` on a pooled connection.
    fn with<T>(&self, f: impl FnOnce(&mut Client) -> Result<T, postgres::Error>) -> Result<T, StoreError> {
        let mut conn = self.pool.get().map_err(|e| StoreError::Backend(format!("postgres: {e}")))?;
        f(&mut conn).map_err(db)
    }

    /// Runs `f` in a transaction that notifies the other replicas about `id` when it commits.
    fn write_notify(
        &self,
        id: &str,
        f: impl FnOnce(&mut postgres::Transaction<'_>) -> Result<u64, postgres::Error>,
    ) -> Result<u64, StoreError> {
        self.with(|c| {
            let mut tx = c.transaction()?;
            let n = f(&mut tx)?;
            tx.execute("SELECT pg_notify($1, $2)", &[&CHANNEL, &id])?;
            tx.commit()?;
            Ok(n)
        })
    }
}

fn gone(id: &str, version: u64) -> StoreError {
    StoreError::Corrupt {
        path: format!("{id}/{version}"),
        message: "this version is no longer stored (deleted by another replica?)".into(),
    }
}

impl ModelStore for PgStore {
    fn list(&self) -> Result<Vec<StoredModel>, StoreError> {
        let rows = self.with(|c| {
            c.query(
                "SELECT m.id, m.current_version, v.version, v.meta
                 FROM focusreg_models m LEFT JOIN focusreg_model_versions v USING (id)
                 ORDER BY m.id, v.version",
                &[],
            )
        })?;
        let mut out: Vec<StoredModel> = Vec::new();
        for row in rows {
            let id: String = row.get(0);
            let current: Option<i64> = row.get(1);
            if out.last().is_none_or(|m| m.id != id) {
                out.push(StoredModel {
                    id: id.clone(),
                    current: current.map(|v| v as u64),
                    versions: Vec::new(),
                    broken: Vec::new(),
                });
            }
            let model = out.last_mut().expect("pushed");
            let (Some(version), Some(meta)) = (row.get::<_, Option<i64>>(2), row.get::<_, Option<String>>(3))
            else {
                continue;
            };
            match serde_json::from_str::<VersionMeta>(&meta) {
                Ok(m) => model.versions.push(m),
                Err(e) => model.broken.push((version as u64, e.to_string())),
            }
        }
        Ok(out)
    }

    fn put_version(&self, meta: &VersionMeta, source: &[u8]) -> Result<(), StoreError> {
        let json = serde_json::to_string(meta).expect("metadata serialises");
        self.write_notify(&meta.id, |tx| {
            tx.execute("INSERT INTO focusreg_models (id) VALUES ($1) ON CONFLICT DO NOTHING", &[&meta.id])?;
            tx.execute(
                "INSERT INTO focusreg_model_versions (id, version, state, meta, source) VALUES ($1, $2, $3, $4, $5)",
                &[&meta.id, &(meta.version as i64), &state_name(&meta.state), &json, &source],
            )
        })?;
        Ok(())
    }

    fn update_meta(&self, meta: &VersionMeta) -> Result<(), StoreError> {
        let json = serde_json::to_string(meta).expect("metadata serialises");
        let n = self.write_notify(&meta.id, |tx| {
            tx.execute(
                "UPDATE focusreg_model_versions SET state = $3, meta = $4 WHERE id = $1 AND version = $2",
                &[&meta.id, &(meta.version as i64), &state_name(&meta.state), &json],
            )
        })?;
        if n == 0 { Err(gone(&meta.id, meta.version)) } else { Ok(()) }
    }

    fn put_features(&self, id: &str, version: u64, features: &[u8]) -> Result<(), StoreError> {
        let n = self.with(|c| {
            c.execute(
                "UPDATE focusreg_model_versions SET features = $3 WHERE id = $1 AND version = $2",
                &[&id, &(version as i64), &features],
            )
        })?;
        if n == 0 { Err(gone(id, version)) } else { Ok(()) }
    }

    fn load_features(&self, id: &str, version: u64) -> Result<Option<Vec<u8>>, StoreError> {
        let row = self.with(|c| {
            c.query_opt(
                "SELECT features FROM focusreg_model_versions WHERE id = $1 AND version = $2",
                &[&id, &(version as i64)],
            )
        })?;
        Ok(row.and_then(|r| r.get::<_, Option<Vec<u8>>>(0)))
    }

    fn load_source(&self, meta: &VersionMeta) -> Result<Vec<u8>, StoreError> {
        let row = self.with(|c| {
            c.query_opt(
                "SELECT source FROM focusreg_model_versions WHERE id = $1 AND version = $2",
                &[&meta.id, &(meta.version as i64)],
            )
        })?;
        let bytes: Vec<u8> = row.ok_or_else(|| gone(&meta.id, meta.version))?.get(0);
        verify_source(meta, bytes, &format!("{}/{}/source", meta.id, meta.version))
    }

    fn put_extra(&self, id: &str, version: u64, name: &str, bytes: &[u8]) -> Result<(), StoreError> {
        self.with(|c| {
            c.execute(
                "INSERT INTO focusreg_model_extras (id, version, name, bytes) VALUES ($1, $2, $3, $4)
                 ON CONFLICT (id, version, name) DO UPDATE SET bytes = EXCLUDED.bytes",
                &[&id, &(version as i64), &name, &bytes],
            )
        })
        .map(|_| ())
    }

    fn load_extra(&self, id: &str, version: u64, name: &str) -> Result<Option<Vec<u8>>, StoreError> {
        let row = self.with(|c| {
            c.query_opt(
                "SELECT bytes FROM focusreg_model_extras WHERE id = $1 AND version = $2 AND name = $3",
                &[&id, &(version as i64), &name],
            )
        })?;
        Ok(row.map(|r| r.get::<_, Vec<u8>>(0)))
    }

    fn set_current(&self, id: &str, version: u64) -> Result<(), StoreError> {
        let n = self.write_notify(id, |tx| {
            tx.execute(
                "UPDATE focusreg_models SET current_version = $2 WHERE id = $1",
                &[&id, &(version as i64)],
            )
        })?;
        if n == 0 { Err(gone(id, version)) } else { Ok(()) }
    }

    fn remove_version(&self, id: &str, version: u64) -> Result<(), StoreError> {
        // Never the served one, whoever marked it so in the meantime.
        self.with(|c| {
            c.execute(
                "DELETE FROM focusreg_model_versions v USING focusreg_models m
                 WHERE v.id = $1 AND v.version = $2 AND m.id = v.id
                   AND m.current_version IS DISTINCT FROM v.version",
                &[&id, &(version as i64)],
            )
        })?;
        Ok(())
    }

    fn delete_model(&self, id: &str) -> Result<(), StoreError> {
        self.write_notify(id, |tx| tx.execute("DELETE FROM focusreg_models WHERE id = $1", &[&id]))?;
        Ok(())
    }

    fn shared(&self) -> bool {
        true
    }

    fn put_camera(&self, id: &str, record: &[u8]) -> Result<(), StoreError> {
        self.with(|c| {
            c.execute(
                "INSERT INTO focusreg_cameras (id, record) VALUES ($1, $2)
                 ON CONFLICT (id) DO UPDATE SET record = EXCLUDED.record",
                &[&id, &record],
            )
        })
        .map(|_| ())
    }

    fn load_camera(&self, id: &str) -> Result<Option<Vec<u8>>, StoreError> {
        let row = self.with(|c| c.query_opt("SELECT record FROM focusreg_cameras WHERE id = $1", &[&id]))?;
        Ok(row.map(|r| r.get::<_, Vec<u8>>(0)))
    }

    fn list_cameras(&self) -> Result<Vec<(String, Vec<u8>)>, StoreError> {
        let rows = self.with(|c| c.query("SELECT id, record FROM focusreg_cameras ORDER BY id", &[]))?;
        Ok(rows.into_iter().map(|r| (r.get(0), r.get(1))).collect())
    }

    fn delete_camera(&self, id: &str) -> Result<bool, StoreError> {
        let n = self.with(|c| c.execute("DELETE FROM focusreg_cameras WHERE id = $1", &[&id]))?;
        Ok(n > 0)
    }
}

/// A background thread that calls `on_change` when another replica changes the store: at
/// once on a notification, and at least every `poll` otherwise (the bound on how stale a
/// replica can be if a notification is lost). Stops when `stop` is set (checked every `poll`).
pub fn watch(
    url: &str,
    poll: Duration,
    stop: Arc<AtomicBool>,
    on_change: impl Fn() + Send + 'static,
) -> Result<JoinHandle<()>, StoreError> {
    let PgUrl { config, tls } = parse_url(url)?;
    Ok(std::thread::Builder::new()
        .name("focusreg-store-watch".into())
        .spawn(move || {
            let mut conn: Option<Client> = None;
            while !stop.load(Ordering::Relaxed) {
                if conn.as_ref().is_none_or(|c| c.is_closed()) {
                    conn = config
                        .connect(tls.clone())
                        .and_then(|mut c| c.batch_execute(&format!("LISTEN {CHANNEL}")).map(|_| c))
                        .inspect_err(|e| tracing::warn!("store notifications unavailable, polling: {e}"))
                        .ok();
                }
                match conn.as_mut() {
                    Some(c) => {
                        let first = c.notifications().timeout_iter(poll).next();
                        match first {
                            // Take whatever else arrived together: one reload covers them all.
                            Ok(Some(_)) => while let Ok(Some(_)) = c.notifications().iter().next() {},
                            Ok(None) => {}
                            Err(e) => {
                                tracing::warn!("store notifications: {e}");
                                conn = None;
                            }
                        }
                    }
                    None => std::thread::sleep(poll),
                }
                if !stop.load(Ordering::Relaxed) {
                    on_change();
                }
            }
        })
        .expect("spawn store watch thread"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ssl_modes_are_understood_and_unknown_ones_refused() {
        for url in [
            "postgres://u:p@localhost/db",
            "postgres://u:p@localhost/db?sslmode=disable",
            "postgres://u:p@localhost/db?sslmode=require",
            "postgresql://u@localhost:5433/db?application_name=focusreg&sslmode=prefer",
        ] {
            let u = parse_url(url).unwrap_or_else(|e| panic!("{url}: {e}"));
            assert_eq!(u.config.get_dbname(), Some("db"), "{url}");
        }
        assert_eq!(
            parse_url("postgres://localhost/db?sslmode=require").unwrap().config.get_ssl_mode(),
            postgres::config::SslMode::Require
        );
        for bad in
            ["postgres://localhost/db?sslmode=verify-ca", "postgres://localhost/db?sslmode=verify-full"]
        {
            assert!(parse_url(bad).is_err(), "{bad}");
        }
        let e = parse_url("postgres://localhost/db?sslmode=verify-full&sslrootcert=/nonexistent.pem")
            .err()
            .unwrap();
        assert!(e.to_string().contains("/nonexistent.pem"), "{e}");
    }
}
