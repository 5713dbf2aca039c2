//! The focusing network's frozen pre-processing settings. They are fixed at training time and
//! shipped beside the weights (`models/focus/config.json`), because the graph only works on
//! inputs built exactly the way its training inputs were.
//!
//! Every length is in **model diameters**: scene and model are scaled by 1 / diameter before
//! anything else, so one network serves parts of any size.

use serde::{Deserialize, Serialize};

/// Pre- and post-processing of the focusing network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FocusNetConfig {
    /// Bumped when the meaning of an input changes.
    pub format_version: u32,
    /// Grid of the first pyramid level; level `l` uses `voxel_l0 * 2^l`.
    pub voxel_l0: f32,
    /// Pyramid levels; the last one holds the superpoints ("nodes").
    pub num_levels: usize,
    /// KPConv radius in units of the level's voxel (2.5 in the reference).
    pub conv_radius: f32,
    /// Radius neighbours kept per level point (nearest first), one entry per level: the
    /// reference's `neighborhood_limits`, frozen at training time.
    pub neighbor_limits: Vec<usize>,
    /// Neighbours in level `l - 1` of a level-`l` point for the strided convolution (levels 1..).
    pub pool_limits: Vec<usize>,
    /// Superpoint kNN graph size (self included).
    pub knn: usize,
    /// Reference vectors per neighbour for the angle embedding.
    pub angle_k: usize,
    /// Geodesic graph edges are kept up to this length, in node voxels.
    pub geodesic_edge: f32,
    /// Geodesic distances are capped here (diameters); also the value of unreachable pairs.
    pub geodesic_cap: f32,
    /// At most this many level-0 scene points (a farther-spread subset is kept beyond it).
    pub max_scene_points: usize,
    /// Hidden width of the attention layers (the model branch's output width).
    pub d_model: usize,
    /// Attention layers (self + cross pairs); the model branch emits one feature set per layer.
    pub num_layers: usize,
    /// A node votes for a center when its objectness logit exceeds this.
    pub objectness_logit: f32,
    /// DBSCAN on the shifted nodes: radius in diameters, and the fewest nodes per center.
    pub dbscan_eps: f32,
    pub dbscan_min_samples: usize,
    /// A center closer than this (diameters) to a stronger one is dropped: a second cluster on
    /// one part, which would only cost a second matching. 0 keeps every cluster (configs
    /// written before this setting existed).
    #[serde(default)]
    pub center_suppression: f32,
}

impl Default for FocusNetConfig {
    /// The settings the shipped network was trained with (see `train/config.py`).
    fn default() -> Self {
        Self {
            format_version: 1,
            voxel_l0: 0.05,
            num_levels: 3,
            conv_radius: 2.5,
            neighbor_limits: vec![32, 32, 32],
            pool_limits: vec![32, 32],
            knn: 16,
            angle_k: 3,
            geodesic_edge: 1.75,
            geodesic_cap: 1.5,
            max_scene_points: 20_000,
            d_model: 64,
            num_layers: 3,
            objectness_logit: 1.0,
            dbscan_eps: 0.08,
            dbscan_min_samples: 4,
            center_suppression: 0.3,
        }
    }
}

impl FocusNetConfig {
    /// Grid size of level `l` (diameters).
    pub fn voxel(&self, level: usize) -> f32 {
        self.voxel_l0 * (1u32 << level) as f32
    }

    /// KPConv radius at level `l` (diameters).
    pub fn radius(&self, level: usize) -> f32 {
        self.conv_radius * self.voxel(level)
    }

    /// Rejects a file that cannot drive the pre-processing (hand-edited or from another build).
    pub fn validate(&self) -> Result<(), String> {
        if self.format_version != 1 {
            return Err(format!("format_version {} (this build reads 1)", self.format_version));
        }
        if self.num_levels < 2 || self.num_levels > 6 {
            return Err(format!("num_levels {}: need 2..=6", self.num_levels));
        }
        if self.neighbor_limits.len() != self.num_levels || self.pool_limits.len() != self.num_levels - 1 {
            return Err(
                "neighbor_limits needs one entry per level and pool_limits one per level after the first"
                    .into(),
            );
        }
        let positive =
            [self.voxel_l0, self.conv_radius, self.geodesic_edge, self.geodesic_cap, self.dbscan_eps];
        if positive.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
            return Err("lengths must be finite and positive".into());
        }
        if !(self.center_suppression.is_finite() && self.center_suppression >= 0.0) {
            return Err("center_suppression must be finite and not negative".into());
        }
        if self.knn < 2 || self.angle_k == 0 || self.angle_k >= self.knn || self.d_model == 0 {
            return Err("knn >= 2, 0 < angle_k < knn and d_model > 0 required".into());
        }
        if self.neighbor_limits.iter().chain(&self.pool_limits).any(|&h| h == 0 || h > 256) {
            return Err("neighbour limits must be in 1..=256".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_config_is_the_default_and_older_configs_keep_every_center() {
        let shipped =
            std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/models/focus/config.json")).unwrap();
        let cfg: FocusNetConfig = serde_json::from_slice(&shipped).unwrap();
        assert_eq!(cfg, FocusNetConfig::default());
        assert!(cfg.validate().is_ok());
        // A config written before center suppression existed: the field is absent, so off.
        let mut old: serde_json::Value = serde_json::from_slice(&shipped).unwrap();
        old.as_object_mut().unwrap().remove("center_suppression");
        let old: FocusNetConfig = serde_json::from_value(old).unwrap();
        assert_eq!(old.center_suppression, 0.0);
        assert!(old.validate().is_ok());
        let bad = FocusNetConfig { center_suppression: -0.1, ..FocusNetConfig::default() };
        assert!(bad.validate().unwrap_err().contains("center_suppression"));
    }
}
