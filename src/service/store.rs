//! Persistent storage of uploaded models, behind a trait so that a backend shared by several
//! replicas can replace the local data directory.
//!
//! The local layout, `DATA/models/<id>/`:
//!
//! ```text
//! current              the version served (text), written atomically
//! <version>/source     the uploaded file, as received
//! <version>/meta.json  VersionMeta (state pending / ready / failed, sizes, checksum of source)
//! <version>/features   the prepared model (model::store container, checksummed)
//! <version>/net-<id>   a network's model-branch features of it (learned::feature_cache)
//! ```
//!
//! and `DATA/cameras/<id>.json` per named camera (its pose, intrinsics, region of interest).
//!
//! Every file is written to a temporary name, fsynced and renamed, and the directory fsynced,
//! so a crash leaves either the old or the new file, never a torn one.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use crate::cloud::Units;
use serde::{Deserialize, Serialize};

/// The state of a stored version.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "state", rename_all = "lowercase")]
pub enum StoredState {
    Pending,
    Ready,
    Failed { reason: String },
}

/// `meta.json` of one version.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VersionMeta {
    pub id: String,
    pub version: u64,
    /// RFC 3339, UTC.
    pub created: String,
    pub source_format: String,
    /// Units the source was uploaded in (older versions: metres).
    #[serde(default)]
    pub units: Units,
    pub source_bytes: u64,
    /// CRC-32 of the source file, checked when it is read back.
    pub source_crc32: u32,
    pub num_vertices: u64,
    pub num_faces: u64,
    #[serde(flatten)]
    pub state: StoredState,
}

/// What the store holds for one model id.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredModel {
    pub id: String,
    /// The version marked as served, if any.
    pub current: Option<u64>,
    /// Every version whose metadata could be read, oldest first.
    pub versions: Vec<VersionMeta>,
    /// Versions whose metadata could not be read (id, version, why).
    pub broken: Vec<(u64, String)>,
}

/// Storage failures.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("{path}: {message}")]
    Corrupt { path: String, message: String },
    /// Another writer got there first (a shared store: two replicas storing one version).
    #[error("{0}")]
    Conflict(String),
    /// The store's server failed or cannot be reached.
    #[error("{0}")]
    Backend(String),
}

/// Where models live. Implementations are called from blocking threads.
pub trait ModelStore: Send + Sync + 'static {
    fn list(&self) -> Result<Vec<StoredModel>, StoreError>;
    /// Stores a new version's source and metadata (before its features exist).
    fn put_version(&self, meta: &VersionMeta, source: &[u8]) -> Result<(), StoreError>;
    fn update_meta(&self, meta: &VersionMeta) -> Result<(), StoreError>;
    fn put_features(&self, id: &str, version: u64, features: &[u8]) -> Result<(), StoreError>;
    /// The features of a version, `None` when they were never written.
    fn load_features(&self, id: &str, version: u64) -> Result<Option<Vec<u8>>, StoreError>;
    /// The source of a version, verified against its checksum.
    fn load_source(&self, meta: &VersionMeta) -> Result<Vec<u8>, StoreError>;
    /// Stores what a network computed from a version (`name` is the network's id).
    fn put_extra(&self, id: &str, version: u64, name: &str, bytes: &[u8]) -> Result<(), StoreError>;
    /// What [`Self::put_extra`] stored, `None` when nothing was.
    fn load_extra(&self, id: &str, version: u64, name: &str) -> Result<Option<Vec<u8>>, StoreError>;
    fn set_current(&self, id: &str, version: u64) -> Result<(), StoreError>;
    fn remove_version(&self, id: &str, version: u64) -> Result<(), StoreError>;
    fn delete_model(&self, id: &str) -> Result<(), StoreError>;
    /// Whether other processes write this store too, so the registry must follow its changes.
    fn shared(&self) -> bool {
        false
    }
    /// Stores (replacing) a named camera's record (`cameras::Camera` as JSON).
    fn put_camera(&self, id: &str, record: &[u8]) -> Result<(), StoreError>;
    /// A camera's record, `None` when there is none.
    fn load_camera(&self, id: &str) -> Result<Option<Vec<u8>>, StoreError>;
    /// Every camera's record, by id.
    fn list_cameras(&self) -> Result<Vec<(String, Vec<u8>)>, StoreError>;
    /// Removes a camera; whether there was one.
    fn delete_camera(&self, id: &str) -> Result<bool, StoreError>;
}

/// The embedded default: a local data directory.
pub struct FsStore {
    root: PathBuf,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io { path: path.display().to_string(), source }
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Writes `bytes` to `path` atomically (temp file, fsync, rename, fsync of the directory).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    write_atomic_with(path, bytes, <std::fs::File as std::io::Write>::write_all)
}

/// [`write_atomic`] with the write itself given, so tests can make it fail (a full disk)
/// after part of the data went out.
fn write_atomic_with(
    path: &Path,
    bytes: &[u8],
    write: impl FnOnce(&mut std::fs::File, &[u8]) -> std::io::Result<()>,
) -> Result<(), StoreError> {
    let dir = path.parent().expect("store paths have a parent");
    let name = path.file_name().expect("store paths have a file name").to_string_lossy();
    let tmp = dir.join(format!(
        ".{name}.tmp-{}-{}",
        std::process::id(),
        TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp).map_err(io(&tmp))?;
        write(&mut f, bytes).map_err(io(&tmp))?;
        f.sync_all().map_err(io(&tmp))?;
        std::fs::rename(&tmp, path).map_err(io(path))?;
        std::fs::File::open(dir).and_then(|d| d.sync_all()).map_err(io(dir))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

impl FsStore {
    /// Opens (creating) `root`; leftovers of interrupted writes and deletes are swept.
    pub fn open(root: &Path) -> Result<Self, StoreError> {
        let models = root.join("models");
        std::fs::create_dir_all(&models).map_err(io(&models))?;
        let trash = root.join("trash");
        if trash.exists() {
            std::fs::remove_dir_all(&trash).map_err(io(&trash))?;
        }
        sweep_temp_files(&models, 2);
        Ok(Self { root: root.to_path_buf() })
    }

    fn model_dir(&self, id: &str) -> PathBuf {
        self.root.join("models").join(id)
    }

    fn version_dir(&self, id: &str, version: u64) -> PathBuf {
        self.model_dir(id).join(version.to_string())
    }

    fn read_meta(path: &Path) -> Result<VersionMeta, StoreError> {
        let bytes = std::fs::read(path).map_err(io(path))?;
        serde_json::from_slice(&bytes)
            .map_err(|e| StoreError::Corrupt { path: path.display().to_string(), message: e.to_string() })
    }
}

impl ModelStore for FsStore {
    fn list(&self) -> Result<Vec<StoredModel>, StoreError> {
        let models = self.root.join("models");
        let mut out = Vec::new();
        for e in std::fs::read_dir(&models).map_err(io(&models))? {
            let e = e.map_err(io(&models))?;
            let id = e.file_name().to_string_lossy().into_owned();
            if !e.path().is_dir() || id.starts_with('.') {
                continue;
            }
            let dir = e.path();
            let current_path = dir.join("current");
            let current = match std::fs::read_to_string(&current_path) {
                Ok(s) => Some(s.trim().parse::<u64>().map_err(|err| StoreError::Corrupt {
                    path: current_path.display().to_string(),
                    message: err.to_string(),
                })?),
                Err(err) if err.kind() == std::io::ErrorKind::NotFound => None,
                Err(err) => {
                    return Err(StoreError::Io { path: current_path.display().to_string(), source: err });
                }
            };
            let mut versions = Vec::new();
            let mut broken = Vec::new();
            for v in std::fs::read_dir(&dir).map_err(io(&dir))? {
                let v = v.map_err(io(&dir))?;
                let Ok(version) = v.file_name().to_string_lossy().parse::<u64>() else { continue };
                match Self::read_meta(&v.path().join("meta.json")) {
                    Ok(m) => versions.push(m),
                    Err(err) => broken.push((version, err.to_string())),
                }
            }
            versions.sort_by_key(|m| m.version);
            out.push(StoredModel { id, current, versions, broken });
        }
        out.sort_by(|a, b| a.id.cmp(&b.id));
        Ok(out)
    }

    fn put_version(&self, meta: &VersionMeta, source: &[u8]) -> Result<(), StoreError> {
        let dir = self.version_dir(&meta.id, meta.version);
        let result = std::fs::create_dir_all(&dir)
            .map_err(io(&dir))
            .and_then(|_| write_atomic(&dir.join("source"), source))
            .and_then(|_| self.update_meta(meta));
        if result.is_err() {
            // A failed upload (a full disk) leaves nothing behind: no version directory, and no
            // model directory when this was its first version.
            let _ = std::fs::remove_dir_all(&dir);
            let _ = std::fs::remove_dir(self.model_dir(&meta.id));
        }
        result
    }

    fn update_meta(&self, meta: &VersionMeta) -> Result<(), StoreError> {
        let path = self.version_dir(&meta.id, meta.version).join("meta.json");
        let bytes = serde_json::to_vec_pretty(meta).expect("metadata serialises");
        write_atomic(&path, &bytes)
    }

    fn put_features(&self, id: &str, version: u64, features: &[u8]) -> Result<(), StoreError> {
        write_atomic(&self.version_dir(id, version).join("features"), features)
    }

    fn load_features(&self, id: &str, version: u64) -> Result<Option<Vec<u8>>, StoreError> {
        read_optional(&self.version_dir(id, version).join("features"))
    }

    fn put_extra(&self, id: &str, version: u64, name: &str, bytes: &[u8]) -> Result<(), StoreError> {
        write_atomic(&self.version_dir(id, version).join(extra_file(name)?), bytes)
    }

    fn load_extra(&self, id: &str, version: u64, name: &str) -> Result<Option<Vec<u8>>, StoreError> {
        read_optional(&self.version_dir(id, version).join(extra_file(name)?))
    }

    fn load_source(&self, meta: &VersionMeta) -> Result<Vec<u8>, StoreError> {
        let path = self.version_dir(&meta.id, meta.version).join("source");
        let bytes = std::fs::read(&path).map_err(io(&path))?;
        verify_source(meta, bytes, &path.display().to_string())
    }

    fn set_current(&self, id: &str, version: u64) -> Result<(), StoreError> {
        write_atomic(&self.model_dir(id).join("current"), version.to_string().as_bytes())
    }

    fn remove_version(&self, id: &str, version: u64) -> Result<(), StoreError> {
        self.discard(&self.version_dir(id, version))
    }

    fn delete_model(&self, id: &str) -> Result<(), StoreError> {
        self.discard(&self.model_dir(id))
    }

    fn put_camera(&self, id: &str, record: &[u8]) -> Result<(), StoreError> {
        let dir = self.root.join("cameras");
        std::fs::create_dir_all(&dir).map_err(io(&dir))?;
        write_atomic(&dir.join(camera_file(id)?), record)
    }

    fn load_camera(&self, id: &str) -> Result<Option<Vec<u8>>, StoreError> {
        read_optional(&self.root.join("cameras").join(camera_file(id)?))
    }

    fn list_cameras(&self) -> Result<Vec<(String, Vec<u8>)>, StoreError> {
        let dir = self.root.join("cameras");
        let entries = match std::fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(StoreError::Io { path: dir.display().to_string(), source: e }),
        };
        let mut out = Vec::new();
        for e in entries {
            let e = e.map_err(io(&dir))?;
            let name = e.file_name().to_string_lossy().into_owned();
            // Temporary files of interrupted writes start with a dot.
            let Some(id) = name.strip_suffix(".json").filter(|_| !name.starts_with('.')) else { continue };
            if let Some(bytes) = read_optional(&e.path())? {
                out.push((id.to_string(), bytes));
            }
        }
        out.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(out)
    }

    fn delete_camera(&self, id: &str) -> Result<bool, StoreError> {
        let dir = self.root.join("cameras");
        let path = dir.join(camera_file(id)?);
        match std::fs::remove_file(&path) {
            Ok(()) => {
                std::fs::File::open(&dir).and_then(|d| d.sync_all()).map_err(io(&dir))?;
                Ok(true)
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(false),
            Err(e) => Err(StoreError::Io { path: path.display().to_string(), source: e }),
        }
    }
}

/// The file of a camera: `<id>.json`, the id checked to be a plain file name (the service
/// validates ids before; this keeps the store safe on its own).
fn camera_file(id: &str) -> Result<String, StoreError> {
    let ok = !id.is_empty()
        && id.len() <= 128
        && !id.starts_with('.')
        && id.bytes().all(|b| b.is_ascii_alphanumeric() || b"-_.".contains(&b));
    if !ok {
        return Err(StoreError::Corrupt { path: id.to_string(), message: "not a valid camera id".into() });
    }
    Ok(format!("{id}.json"))
}

/// A file's bytes, `None` when it does not exist.
fn read_optional(path: &Path) -> Result<Option<Vec<u8>>, StoreError> {
    match std::fs::read(path) {
        Ok(b) => Ok(Some(b)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(StoreError::Io { path: path.display().to_string(), source: e }),
    }
}

/// The file name of an extra: `net-<name>`, the name checked to be a plain file name.
fn extra_file(name: &str) -> Result<String, StoreError> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_');
    if !ok {
        return Err(StoreError::Corrupt { path: name.to_string(), message: "not a valid extra name".into() });
    }
    Ok(format!("net-{name}"))
}

impl FsStore {
    /// Moves a directory to the trash first, so a crash mid-delete never leaves half of it
    /// looking like a model; the trash is emptied now and at the next start.
    fn discard(&self, dir: &Path) -> Result<(), StoreError> {
        if !dir.exists() {
            return Ok(());
        }
        let trash = self.root.join("trash");
        std::fs::create_dir_all(&trash).map_err(io(&trash))?;
        let target = trash.join(format!(
            "{}-{}-{}",
            dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
            std::process::id(),
            TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::rename(dir, &target).map_err(io(dir))?;
        std::fs::remove_dir_all(&target).map_err(io(&target))
    }
}

/// Checks a version's source read back (from `path`) against the size and checksum in its
/// metadata, whichever store it came from.
pub fn verify_source(meta: &VersionMeta, bytes: Vec<u8>, path: &str) -> Result<Vec<u8>, StoreError> {
    let crc = crc32fast::hash(&bytes);
    if bytes.len() as u64 != meta.source_bytes || crc != meta.source_crc32 {
        return Err(StoreError::Corrupt {
            path: path.to_string(),
            message: format!(
                "{} bytes with checksum {crc:08x}, expected {} bytes with {:08x}",
                bytes.len(),
                meta.source_bytes,
                meta.source_crc32
            ),
        });
    }
    Ok(bytes)
}

/// Removes the temporary files of writes a crash interrupted (`.<name>.tmp-*`), in `dir` and
/// `depth` levels below it (models/<id>/ and models/<id>/<version>/).
fn sweep_temp_files(dir: &Path, depth: usize) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let path = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        if path.is_dir() {
            if depth > 0 {
                sweep_temp_files(&path, depth - 1);
            }
        } else if name.starts_with('.') && name.contains(".tmp-") {
            match std::fs::remove_file(&path) {
                Ok(()) => {
                    tracing::info!(path = %path.display(), "removed the leftover of an interrupted write")
                }
                Err(err) => {
                    tracing::warn!(path = %path.display(), "cannot remove a leftover temporary file: {err}")
                }
            }
        }
    }
}

/// Now as RFC 3339 UTC with second precision (`2026-12-21T16:00:00Z`).
pub fn now_rfc3339() -> String {
    humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(id: &str, version: u64, source: &[u8]) -> VersionMeta {
        VersionMeta {
            id: id.into(),
            version,
            created: now_rfc3339(),
            source_format: "stl".into(),
            units: Units::Mm,
            source_bytes: source.len() as u64,
            source_crc32: crc32fast::hash(source),
            num_vertices: 4,
            num_faces: 4,
            state: StoredState::Pending,
        }
    }

    #[test]
    fn versions_round_trip_and_delete_leaves_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let store = FsStore::open(dir.path()).unwrap();
        let m1 = meta("part", 1, b"solid a");
        store.put_version(&m1, b"solid a").unwrap();
        store.put_features("part", 1, b"features").unwrap();
        store.set_current("part", 1).unwrap();
        let mut m2 = meta("part", 2, b"solid b");
        store.put_version(&m2, b"solid b").unwrap();
        m2.state = StoredState::Failed { reason: "no faces".into() };
        store.update_meta(&m2).unwrap();
        let listed = store.list().unwrap();
        assert_eq!(listed.len(), 1);
        assert_eq!(listed[0].current, Some(1));
        assert_eq!(listed[0].versions, vec![m1.clone(), m2.clone()]);
        assert_eq!(store.load_features("part", 1).unwrap().unwrap(), b"features");
        assert_eq!(store.load_features("part", 2).unwrap(), None);
        assert_eq!(store.load_source(&m1).unwrap(), b"solid a");
        store.delete_model("part").unwrap();
        assert!(store.list().unwrap().is_empty());
        assert!(
            !dir.path().join("trash").exists()
                || std::fs::read_dir(dir.path().join("trash")).unwrap().count() == 0
        );
    }

    #[test]
    fn corrupt_source_and_meta_are_reported() {
        let dir = tempfile::tempdir().unwrap();
        let store = FsStore::open(dir.path()).unwrap();
        let m = meta("p", 1, b"abc");
        store.put_version(&m, b"abc").unwrap();
        std::fs::write(dir.path().join("models/p/1/source"), b"abd").unwrap();
        assert!(matches!(store.load_source(&m), Err(StoreError::Corrupt { .. })));
        std::fs::write(dir.path().join("models/p/1/meta.json"), b"{not json").unwrap();
        let listed = store.list().unwrap();
        assert!(listed[0].versions.is_empty());
        assert_eq!(listed[0].broken.len(), 1);
    }

    fn enospc() -> std::io::Error {
        std::io::Error::from_raw_os_error(28)
    }

    #[test]
    fn a_full_disk_fails_the_write_and_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("features");
        write_atomic(&path, b"old version").unwrap();
        // The disk fills up half-way through the new file.
        let r = write_atomic_with(&path, b"the new, longer version", |f, b| {
            std::io::Write::write_all(f, &b[..8])?;
            Err(enospc())
        });
        match r {
            Err(StoreError::Io { source, .. }) => assert_eq!(source.raw_os_error(), Some(28)),
            other => panic!("{other:?}"),
        }
        assert_eq!(std::fs::read(&path).unwrap(), b"old version");
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names, ["features"], "the temporary file was removed");
    }

    #[test]
    fn leftovers_of_interrupted_writes_are_swept_at_open() {
        let dir = tempfile::tempdir().unwrap();
        let store = FsStore::open(dir.path()).unwrap();
        let m = meta("p", 1, b"abc");
        store.put_version(&m, b"abc").unwrap();
        let v = dir.path().join("models/p/1");
        std::fs::write(v.join(".features.tmp-99-1"), b"half").unwrap();
        std::fs::write(dir.path().join("models/p/.current.tmp-99-2"), b"1").unwrap();
        FsStore::open(dir.path()).unwrap();
        assert!(!v.join(".features.tmp-99-1").exists());
        assert!(!dir.path().join("models/p/.current.tmp-99-2").exists());
        assert_eq!(store.load_source(&m).unwrap(), b"abc");
    }

    #[test]
    fn extras_are_stored_beside_the_version_under_checked_names() {
        let dir = tempfile::tempdir().unwrap();
        let store = FsStore::open(dir.path()).unwrap();
        let m = meta("p", 1, b"abc");
        store.put_version(&m, b"abc").unwrap();
        assert_eq!(store.load_extra("p", 1, "focusnet-0a1b2c3d").unwrap(), None);
        store.put_extra("p", 1, "focusnet-0a1b2c3d", b"branch").unwrap();
        assert_eq!(store.load_extra("p", 1, "focusnet-0a1b2c3d").unwrap().unwrap(), b"branch");
        assert!(dir.path().join("models/p/1/net-focusnet-0a1b2c3d").is_file());
        for bad in ["", "../x", "a/b", "x.y"] {
            assert!(store.put_extra("p", 1, bad, b"x").is_err(), "{bad:?}");
        }
        // The timestamp format of the metadata.
        let t = now_rfc3339();
        assert!(t.len() == 20 && t.ends_with('Z') && t.as_bytes()[10] == b'T', "{t}");
    }
}
