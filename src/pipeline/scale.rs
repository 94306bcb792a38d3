//! Stage 4, metric scale of the object mesh (paper §3.2, Eq. S3–S4).
//!
//! 1. Back-project every valid (gauged) depth pixel inside S_vis through its pixel centre:
//!    `p = D(u, v) K⁻¹ [u + ½, v + ½, 1]ᵀ`.
//! 2. Robust depth filter: keep depths within `k` scaled MADs (1.4826 · MAD) of the median.
//! 3. Statistical outlier removal: drop points whose mean distance to their `n` nearest
//!    neighbours exceeds the mean of that statistic by `ratio` standard deviations.
//! 4. `s_sph = r(P) / r(V)` with `r(X) = max ‖x − median(X)‖`, medians coordinate-wise.
//!
//! Fallback (too few points, flagged): the amodal mask's extent (box diagonal, pixels) at the
//! median metric depth of the valid pixels inside S_a, against the mesh's box diagonal.

use glam::{DVec3, Vec3};

use super::config::ScaleConfig;
use super::depth::median;
use super::{StageError, StageId, Warning};
use crate::camera::{CameraIntrinsics, pixel_centre};
use crate::geometry::TriMesh;
use crate::geometry::kdtree::KdTree;
use crate::raster::{DepthMap, Mask};

#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ScaleOutput {
    /// Multiply the generated mesh by this to get metres.
    pub s_sph: f64,
    /// Back-projected points kept after both filters, camera frame.
    #[serde(skip)]
    pub cloud: Vec<Vec3>,
    pub points_backprojected: usize,
    pub removed_by_depth: usize,
    pub removed_as_outliers: usize,
    /// Coordinate-wise median of the kept cloud (camera frame), when there is one.
    pub cloud_median: Option<[f64; 3]>,
    pub cloud_radius_m: f64,
    pub mesh_radius: f64,
    /// True when the mask-extent fallback decided.
    pub fallback: bool,
}

#[allow(clippy::too_many_arguments)]
pub fn metric_scale(
    mesh: &TriMesh,
    camera: &CameraIntrinsics,
    depth: &DepthMap,
    visible: &Mask,
    amodal: &Mask,
    hand_depth_m: Option<f64>,
    config: &ScaleConfig,
    warnings: &mut Vec<Warning>,
) -> Result<ScaleOutput, StageError> {
    let err = |message: String| StageError::input(StageId::Scale, message);
    mesh.sanity_check().map_err(|e| StageError::mesh(StageId::Scale, "object mesh", e))?;
    let mesh_pts: Vec<DVec3> = mesh.positions.iter().map(|p| p.as_dvec3()).collect();
    let mesh_radius = enclosing_radius(&mesh_pts);
    if mesh_radius.is_nan() || mesh_radius <= 1e-9 {
        return Err(err("the object mesh has no extent (all vertices at one point)".into()));
    }
    let (w, h) = (visible.width, visible.height);
    if (depth.width, depth.height) != (w, h) {
        return Err(err(format!("depth is {}×{} but the mask is {w}×{h}", depth.width, depth.height)));
    }
    let backproject = |k: usize| -> Option<DVec3> {
        let (u, v) = (k as u32 % w, k as u32 / w);
        let d = f64::from(depth.at(u, v)?);
        Some(camera.unproject(pixel_centre(u, v), d))
    };
    let raw: Vec<DVec3> =
        (0..visible.data.len()).filter(|&k| visible.data[k]).filter_map(backproject).collect();
    let points_backprojected = raw.len();

    // Robust depth filter.
    let mut z: Vec<f64> = raw.iter().map(|p| p.z).collect();
    let kept_depth: Vec<DVec3> = if z.is_empty() {
        Vec::new()
    } else {
        let med = median(&mut z);
        let mut dev: Vec<f64> = z.iter().map(|v| (v - med).abs()).collect();
        let mad = 1.4826 * median(&mut dev);
        let limit = (config.depth_mad_k * mad).max(1e-6 * med);
        raw.iter().copied().filter(|p| (p.z - med).abs() <= limit).collect()
    };
    let removed_by_depth = points_backprojected - kept_depth.len();

    // Statistical outlier removal.
    let cloud = remove_outliers(&kept_depth, config.outlier_neighbours as usize, config.outlier_std_ratio);
    let removed_as_outliers = kept_depth.len() - cloud.len();

    if cloud.len() < config.min_points as usize {
        warnings.push(Warning {
            stage: StageId::Scale,
            message: format!(
                "only {} depth points inside the visible mask (need {}): scale from the amodal mask's extent at its median depth",
                cloud.len(),
                config.min_points
            ),
        });
        let s_sph = match mask_extent_scale(mesh, camera, depth, amodal, None) {
            Some(s) => s,
            None => {
                let s = hand_depth_m.and_then(|z| mask_extent_scale(mesh, camera, depth, amodal, Some(z)));
                let s = s.ok_or_else(|| {
                    err("no valid depth inside the amodal mask and no contacting hand to take a depth from: \
                         the object's metric size cannot be estimated"
                        .into())
                })?;
                warnings.push(Warning {
                    stage: StageId::Scale,
                    message:
                        "no valid depth inside the amodal mask either: the mask's extent is taken at the \
                              contacting hand's wrist depth"
                            .into(),
                });
                s
            }
        };
        return Ok(ScaleOutput {
            s_sph,
            cloud: cloud.iter().map(|p| p.as_vec3()).collect(),
            points_backprojected,
            removed_by_depth,
            removed_as_outliers,
            cloud_median: None,
            cloud_radius_m: 0.0,
            mesh_radius,
            fallback: true,
        });
    }
    let centre = coordinate_median(&cloud);
    let cloud_radius_m = enclosing_radius(&cloud);
    Ok(ScaleOutput {
        s_sph: cloud_radius_m / mesh_radius,
        cloud: cloud.iter().map(|p| p.as_vec3()).collect(),
        points_backprojected,
        removed_by_depth,
        removed_as_outliers,
        cloud_median: Some(centre.to_array()),
        cloud_radius_m,
        mesh_radius,
        fallback: false,
    })
}

/// `r(X) = max ‖x − median(X)‖` with the coordinate-wise median.
pub fn enclosing_radius(points: &[DVec3]) -> f64 {
    let c = coordinate_median(points);
    points.iter().map(|p| (*p - c).length()).fold(0.0, f64::max)
}

pub fn coordinate_median(points: &[DVec3]) -> DVec3 {
    if points.is_empty() {
        return DVec3::ZERO;
    }
    let axis = |f: fn(&DVec3) -> f64| {
        let mut v: Vec<f64> = points.iter().map(f).collect();
        median(&mut v)
    };
    DVec3::new(axis(|p| p.x), axis(|p| p.y), axis(|p| p.z))
}

fn remove_outliers(points: &[DVec3], neighbours: usize, ratio: f64) -> Vec<DVec3> {
    if points.len() <= neighbours + 1 || neighbours == 0 {
        return points.to_vec();
    }
    let tree = KdTree::new(points.iter().map(|p| p.as_vec3()).collect());
    let mut knn = Vec::new();
    let mean_dist: Vec<f64> = points
        .iter()
        .map(|p| {
            // The nearest is the point itself (distance 0): ask for one more.
            tree.k_nearest_squared(p.as_vec3(), neighbours + 1, &mut knn);
            knn.iter().skip(1).map(|d2| f64::from(d2.sqrt())).sum::<f64>() / neighbours as f64
        })
        .collect();
    let n = mean_dist.len() as f64;
    let mu = mean_dist.iter().sum::<f64>() / n;
    let sigma = (mean_dist.iter().map(|d| (d - mu).powi(2)).sum::<f64>() / n).sqrt();
    let limit = mu + ratio * sigma;
    points.iter().zip(&mean_dist).filter(|(_, d)| **d <= limit).map(|(p, _)| *p).collect()
}

/// The scale that gives the mesh the metric extent of the amodal mask's box at the median depth
/// inside the mask, or at `at_depth_m` when given.
fn mask_extent_scale(
    mesh: &TriMesh,
    camera: &CameraIntrinsics,
    depth: &DepthMap,
    amodal: &Mask,
    at_depth_m: Option<f64>,
) -> Option<f64> {
    let b = amodal.bounding_box()?;
    let z = match at_depth_m {
        Some(z) => z.is_finite().then_some(z).filter(|z| *z > 0.0)?,
        None => {
            let mut d: Vec<f64> = (0..amodal.data.len())
                .filter(|&k| amodal.data[k])
                .filter_map(|k| depth.at(k as u32 % amodal.width, k as u32 / amodal.width))
                .map(f64::from)
                .collect();
            if d.is_empty() {
                return None;
            }
            median(&mut d)
        }
    };
    let f = 0.5 * (camera.fx + camera.fy);
    let metric_extent = b.diagonal() * z / f;
    let mesh_extent = f64::from(mesh.aabb()?.extent().length());
    (mesh_extent > 0.0).then(|| metric_extent / mesh_extent)
}
