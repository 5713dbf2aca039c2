//! A CAD model prepared for registration: everything the pipeline needs that depends only on
//! the model, computed once at upload and stored (see [`store`]) so that a request never pays
//! for it.

pub mod store;

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::cloud::{Mesh, PointCloud};
use crate::features::ppf::{PpfQuantisation, PpfTable};
use crate::geometry::sampling::{ModelSize, sample_surface};
use crate::geometry::voxel::voxel_downsample;

/// Bumped whenever the content or meaning of [`PreparedModel`] changes, so that a model stored
/// by an older build is recomputed instead of misread.
pub const FEATURE_VERSION: u32 = 6;

/// How a model is prepared; the defaults follow the model's own size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PrepareParams {
    /// Model voxel size in metres; `None` = diameter / 40 (the bench convention).
    pub voxel: Option<f64>,
    /// PPF sampling distance and distance step, in voxels (Drost: 0.05 diameter = 2 voxels).
    pub ppf_step_voxels: f32,
    /// Angle bins over [0, pi] of the pair features (15 = 12 degrees).
    pub ppf_angle_bins: u32,
    /// Most model pairs kept per feature bucket (see `PpfTable::build`).
    pub ppf_bucket_cap: usize,
    /// Seed of the surface sampling.
    pub seed: u64,
}

impl Default for PrepareParams {
    fn default() -> Self {
        Self { voxel: None, ppf_step_voxels: 2.0, ppf_angle_bins: 15, ppf_bucket_cap: 100, seed: 0 }
    }
}

/// Problems preparing a model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("the mesh has no surface area (no faces or all degenerate)")]
    NoSurface,
    #[error(
        "the model is {diameter_m:.3e} m across; expected between 1 mm and 10 m (is the file in metres?)"
    )]
    ImplausibleSize { diameter_m: f64 },
    #[error("voxel size {0} must be positive and smaller than the model")]
    BadVoxel(f64),
}

/// The voxel size for a model of this size, or why the size is unusable.
fn check_size(size: &ModelSize, params: &PrepareParams) -> Result<f64, ModelError> {
    if !(1e-3..=10.0).contains(&size.diameter) {
        return Err(ModelError::ImplausibleSize { diameter_m: size.diameter });
    }
    let voxel = params.voxel.unwrap_or_else(|| size.default_voxel());
    if !(voxel > 0.0 && voxel < size.diameter) {
        return Err(ModelError::BadVoxel(voxel));
    }
    Ok(voxel)
}

/// FNV-1a (64 bit) over the encoded parameters and samples: stable across builds and
/// platforms, unlike the standard library's hashers.
fn fingerprint(params: &PrepareParams, voxel: f64, samples: &PointCloud) -> u64 {
    let bytes = postcard::to_stdvec(&(FEATURE_VERSION, params, voxel, samples))
        .expect("in-memory serialisation of plain data cannot fail");
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3))
}

/// The precomputed features of one CAD model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PreparedModel {
    pub feature_version: u32,
    pub params: PrepareParams,
    /// Largest distance between two mesh vertices.
    pub diameter: f64,
    /// Area-weighted surface centroid: the point an instance "center" refers to.
    pub center: Point3<f64>,
    /// Largest vertex distance from `center`.
    pub radius: f64,
    pub extents: Vector3<f64>,
    pub voxel: f64,
    pub num_vertices: usize,
    pub num_faces: usize,
    pub surface_area: f64,
    /// Surface samples at the voxel size with outward CAD normals (verification, ICP).
    pub samples: PointCloud,
    /// Samples at the PPF step (the points of the pair table).
    pub ppf_points: PointCloud,
    pub ppf: PpfTable,
    /// Model-frame transforms under which the part looks the same (identity excluded), found
    /// at upload ([`PreparedModel::find_symmetries`]); empty when none, or not searched.
    pub symmetries: Vec<crate::geometry::Pose>,
    /// Model-frame turns under which the part looks almost, but not exactly, the same (a
    /// rotor about its shaft): each found pose is also tried turned by them
    /// ([`crate::pose::ambiguity`]). Empty for most parts.
    pub near_symmetries: Vec<crate::geometry::Pose>,
    /// Identifies this preparation (a hash of its parameters and samples): the key under
    /// which the learned layer keeps each network's features of the model.
    pub fingerprint: u64,
}

impl PreparedModel {
    /// Prepares a mesh (metres). Deterministic for given parameters.
    pub fn prepare(mesh: &Mesh, params: &PrepareParams) -> Result<Self, ModelError> {
        let area = mesh.surface_area();
        if area.is_nan() || area <= 0.0 {
            return Err(ModelError::NoSurface);
        }
        let size = ModelSize::of_mesh(mesh);
        let voxel = check_size(&size, params)?;
        // Dense samples (about 30 per voxel cell of surface) reduced to one per cell give an
        // even cloud whatever the triangulation.
        let dense_n = ((30.0 * area / (voxel * voxel)) as usize).clamp(10_000, 2_000_000);
        let dense = sample_surface(mesh, dense_n, params.seed);
        let samples = voxel_downsample(&dense, voxel);
        Ok(Self::from_samples(samples, size, voxel, params, mesh.vertices.len(), mesh.faces.len(), area))
    }

    /// Prepares a model given as a point cloud (a scan of the part, or CAD exported as points).
    /// Missing normals are estimated and pointed away from the centroid, which is right for
    /// the closed, roughly convex surfaces parts have.
    pub fn prepare_cloud(cloud: &PointCloud, params: &PrepareParams) -> Result<Self, ModelError> {
        if cloud.len() < 16 {
            return Err(ModelError::NoSurface);
        }
        let (lo, hi) = crate::geometry::sampling::bounds(&cloud.points);
        let diameter = crate::geometry::sampling::diameter(&cloud.points);
        let pre = ModelSize { diameter, center: Point3::origin(), radius: 0.0, extents: (hi - lo).cast() };
        let voxel = check_size(&pre, params)?;
        let oriented = match &cloud.normals {
            Some(_) => cloud.clone(),
            None => {
                let c = crate::geometry::sampling::centroid(&cloud.points).cast::<f32>();
                let normals = crate::geometry::normals::estimate_normals_of(
                    &cloud.points,
                    crate::geometry::normals::NormalParams { k: 12, radius: None },
                    c,
                )
                .normals
                .into_iter()
                // Estimated toward the centroid; parts are seen from outside.
                .map(|n| -n)
                .collect();
                PointCloud::with_normals(cloud.points.clone(), normals)
            }
        };
        let samples = voxel_downsample(&oriented, voxel);
        let center = crate::geometry::sampling::centroid(&samples.points);
        let size = ModelSize {
            diameter,
            center,
            radius: crate::geometry::sampling::radius_about(&cloud.points, &center),
            extents: pre.extents,
        };
        // Surface area estimate: one voxel face per sample.
        let area = samples.len() as f64 * voxel * voxel;
        Ok(Self::from_samples(samples, size, voxel, params, cloud.len(), 0, area))
    }

    fn from_samples(
        samples: PointCloud,
        size: ModelSize,
        voxel: f64,
        params: &PrepareParams,
        num_vertices: usize,
        num_faces: usize,
        surface_area: f64,
    ) -> Self {
        let step = params.ppf_step_voxels as f64 * voxel;
        let ppf_points = voxel_downsample(&samples, step);
        let quant = PpfQuantisation::new(step as f32, params.ppf_angle_bins, size.diameter as f32);
        let normals = ppf_points.normals.as_ref().expect("sampled clouds carry normals");
        let ppf = PpfTable::build(&ppf_points.points, normals, quant, params.ppf_bucket_cap);
        let fingerprint = fingerprint(params, voxel, &samples);
        let near_symmetries = crate::geometry::near_symmetry::near_symmetries(
            &samples.points,
            samples.normals.as_deref().expect("sampled clouds carry normals"),
            size.center,
            voxel,
        );
        Self {
            feature_version: FEATURE_VERSION,
            params: *params,
            diameter: size.diameter,
            center: size.center,
            radius: size.radius,
            extents: size.extents,
            voxel,
            num_vertices,
            num_faces,
            surface_area,
            samples,
            ppf_points,
            ppf,
            symmetries: Vec::new(),
            near_symmetries,
            fingerprint,
        }
    }

    /// Searches the mesh's rotational symmetries (a second or two) and keeps them: the
    /// service returns canonical poses of symmetric parts with them.
    pub fn find_symmetries(mut self, mesh: &Mesh) -> Self {
        let found = crate::geometry::symmetry::find_symmetries(mesh, &Default::default());
        self.symmetries = found.transforms.into_iter().filter(|s| s.rotation.angle() > 1e-9).collect();
        self
    }

    /// Smallest box extent: a bound on how close two instance centers can be.
    pub fn min_extent(&self) -> f64 {
        self.extents.min()
    }
}
