//! Proposals: the scene points within a ball around each predicted center, the input of
//! pair-wise matching. Radius = factor x model radius (the reference uses 1.2-1.5), and the
//! fine level is capped at 4096 points like the reference crop.

use nalgebra::Point3;

use super::Center;
use crate::geometry::ball_query::ball_query;
use crate::model::PreparedModel;
use crate::scene::SceneData;

/// Crop settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProposalParams {
    /// Ball radius in model radii.
    pub radius_factor: f64,
    /// Most fine-level points kept (uniform random subset when more).
    pub max_points: usize,
}

impl Default for ProposalParams {
    fn default() -> Self {
        Self { radius_factor: 1.5, max_points: 4096 }
    }
}

/// One instance's crop: indices into the scene's fine and coarse levels.
#[derive(Debug, Clone, PartialEq)]
pub struct Proposal {
    pub center: Center,
    pub radius: f64,
    pub fine: Vec<usize>,
    pub coarse: Vec<usize>,
}

/// Crops one proposal per center; centers whose ball holds no coarse point are dropped.
pub fn make_proposals(
    scene: &SceneData,
    model: &PreparedModel,
    centers: &[Center],
    params: &ProposalParams,
) -> Vec<Proposal> {
    let radius = params.radius_factor * model.radius;
    centers
        .iter()
        .enumerate()
        .filter_map(|(k, c)| {
            let q: Point3<f32> = c.position.cast();
            let fine = ball_query(&scene.fine.index, &q, radius as f32, params.max_points, k as u64);
            let coarse = ball_query(&scene.coarse.index, &q, radius as f32, usize::MAX, k as u64);
            (!coarse.is_empty()).then_some(Proposal { center: *c, radius, fine, coarse })
        })
        .collect()
}
