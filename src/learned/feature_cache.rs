//! The model-branch features of one network, per prepared model: computed once (at upload, or
//! at the first request that needs them), kept in memory keyed by the model's fingerprint, and
//! exported as bytes that the registry stores beside the model's own features.
//!
//! The features belong to the network, not to the model: a model prepared without a network,
//! or under other weights, stays valid, and the network computes what it lacks. Stored bytes
//! carry the network id and a checksum, so features of other weights or a damaged file are
//! refused, never used (their shapes would fit and their values would be silently wrong).

use std::sync::{Arc, RwLock};

use rustc_hash::FxHashMap;
use serde::Serialize;
use serde::de::DeserializeOwned;

use super::runtime::{LearnedError, ensure_same_network};
use crate::model::PreparedModel;

const MAGIC: &[u8; 8] = b"FRNETF01";

/// Features of one network, by model fingerprint.
pub struct FeatureCache<F> {
    network: String,
    entries: RwLock<FxHashMap<u64, Arc<F>>>,
}

impl<F: Serialize + DeserializeOwned> FeatureCache<F> {
    pub fn new(network: &str) -> Self {
        Self { network: network.to_string(), entries: RwLock::default() }
    }

    /// The features of `model`, computing them with `compute` the first time.
    pub fn get_or_compute(
        &self,
        model: &PreparedModel,
        compute: impl FnOnce() -> Result<F, LearnedError>,
    ) -> Result<Arc<F>, LearnedError> {
        if let Some(f) = self.get(model) {
            return Ok(f);
        }
        // Computed outside the lock: two requests racing on a new model both compute, and the
        // results are identical (the branches are deterministic).
        let f = Arc::new(compute()?);
        self.entries.write().unwrap_or_else(|p| p.into_inner()).insert(model.fingerprint, Arc::clone(&f));
        Ok(f)
    }

    pub fn get(&self, model: &PreparedModel) -> Option<Arc<F>> {
        self.entries.read().unwrap_or_else(|p| p.into_inner()).get(&model.fingerprint).cloned()
    }

    /// Drops the features of a model that is no longer served.
    pub fn forget(&self, model: &PreparedModel) {
        self.entries.write().unwrap_or_else(|p| p.into_inner()).remove(&model.fingerprint);
    }

    pub fn len(&self) -> usize {
        self.entries.read().unwrap_or_else(|p| p.into_inner()).len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The cached features of `model` as stored bytes: magic, network id, CRC-32, payload.
    pub fn export(&self, model: &PreparedModel) -> Option<Vec<u8>> {
        let f = self.get(model)?;
        let payload = postcard::to_stdvec(&*f).expect("in-memory serialisation of plain data cannot fail");
        let id = self.network.as_bytes();
        let mut out = Vec::with_capacity(16 + id.len() + payload.len());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&(id.len() as u32).to_le_bytes());
        out.extend_from_slice(id);
        out.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
        out.extend_from_slice(&payload);
        Some(out)
    }

    /// Features stored earlier by [`Self::export`] for `model`; refused when they are another
    /// network's or damaged.
    pub fn import(&self, model: &PreparedModel, bytes: &[u8]) -> Result<(), LearnedError> {
        let bad = |why: &str| LearnedError::Inference(format!("stored network features: {why}"));
        let rest = bytes.strip_prefix(MAGIC.as_slice()).ok_or_else(|| bad("bad magic"))?;
        let (len, rest) = rest.split_at_checked(4).ok_or_else(|| bad("truncated"))?;
        let len = u32::from_le_bytes(len.try_into().expect("4 bytes")) as usize;
        let (id, rest) = rest.split_at_checked(len).ok_or_else(|| bad("truncated"))?;
        ensure_same_network(&String::from_utf8_lossy(id), &self.network)?;
        let (crc, payload) = rest.split_at_checked(4).ok_or_else(|| bad("truncated"))?;
        if u32::from_le_bytes(crc.try_into().expect("4 bytes")) != crc32fast::hash(payload) {
            return Err(bad("checksum mismatch"));
        }
        let f: F = postcard::from_bytes(payload).map_err(|e| bad(&e.to_string()))?;
        self.entries.write().unwrap_or_else(|p| p.into_inner()).insert(model.fingerprint, Arc::new(f));
        Ok(())
    }
}

/// A network with a model branch whose output it caches: what [`ModelBranch`] is built on.
pub trait CachedBranch: Send + Sync {
    type Features: Serialize + DeserializeOwned + Send + Sync;
    fn id(&self) -> &str;
    fn cache(&self) -> &FeatureCache<Self::Features>;
    /// The features of `model`, from the cache or computed now.
    fn features_of(&self, model: &PreparedModel) -> Result<Arc<Self::Features>, LearnedError>;
}

impl<N: CachedBranch> ModelBranch for N {
    fn network_id(&self) -> &str {
        self.id()
    }

    fn prepare(&self, model: &PreparedModel) -> Result<(), LearnedError> {
        self.features_of(model).map(|_| ())
    }

    fn export(&self, model: &PreparedModel) -> Option<Vec<u8>> {
        self.cache().export(model)
    }

    fn import(&self, model: &PreparedModel, bytes: &[u8]) -> Result<(), LearnedError> {
        self.cache().import(model, bytes)
    }

    fn forget(&self, model: &PreparedModel) {
        self.cache().forget(model)
    }
}

/// What the registry needs of a network with a model branch: prepare, persist, restore and
/// forget the features of a model, whatever the network.
pub trait ModelBranch: Send + Sync {
    /// The weights' id; also the name of the stored features beside the model.
    fn network_id(&self) -> &str;
    /// Computes the features of `model` (if not cached yet).
    fn prepare(&self, model: &PreparedModel) -> Result<(), LearnedError>;
    fn export(&self, model: &PreparedModel) -> Option<Vec<u8>>;
    fn import(&self, model: &PreparedModel, bytes: &[u8]) -> Result<(), LearnedError>;
    fn forget(&self, model: &PreparedModel);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::PrepareParams;

    fn model() -> PreparedModel {
        PreparedModel::prepare(&crate::synth::shapes::builtin("nut").unwrap(), &PrepareParams::default())
            .unwrap()
    }

    #[test]
    fn computed_once_exported_and_imported_by_the_same_network_only() {
        let m = model();
        let cache: FeatureCache<Vec<f32>> = FeatureCache::new("net-a");
        let mut calls = 0;
        for _ in 0..3 {
            let f = cache
                .get_or_compute(&m, || {
                    calls += 1;
                    Ok(vec![1.0, 2.0])
                })
                .unwrap();
            assert_eq!(*f, vec![1.0, 2.0]);
        }
        assert_eq!(calls, 1);
        let bytes = cache.export(&m).unwrap();
        let again: FeatureCache<Vec<f32>> = FeatureCache::new("net-a");
        again.import(&m, &bytes).unwrap();
        assert_eq!(*again.get(&m).unwrap(), vec![1.0, 2.0]);
        // Another network's features are refused, and so is a flipped byte.
        let other: FeatureCache<Vec<f32>> = FeatureCache::new("net-b");
        assert!(matches!(other.import(&m, &bytes), Err(LearnedError::StaleFeatures { .. })));
        let mut bad = bytes.clone();
        *bad.last_mut().unwrap() ^= 1;
        assert!(again.import(&m, &bad).is_err());
        assert!(again.import(&m, &bytes[..10]).is_err());
        again.forget(&m);
        assert!(again.is_empty());
    }
}
