//! Stage 1, the depth gauge (paper §3.1, S2.1): γ = median over body vertices with valid
//! projected depth of `v_z / D(x_v)`; the pipeline then uses `γ D` everywhere.
//!
//! Only vertices whose normal faces the camera take part: a vertex on the far side of the body
//! projects onto the near side's depth and would bias γ by the body's thickness (about 5 % at 2 m).
//! The pixel of a vertex is the one containing its projection (nearest pixel centre).

use super::{StageError, StageId};
use crate::camera::CameraIntrinsics;
use crate::geometry::TriMesh;
use crate::raster::DepthMap;

/// Fewer usable vertices than this and γ is not trusted.
pub const MIN_SAMPLES: usize = 50;

/// The depth gauge's decision.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct DepthGauge {
    /// Multiply the depth map by this.
    pub gamma: f64,
    /// Vertices that took part.
    pub samples: usize,
    /// Median absolute deviation of the ratios, relative to γ (a spread; small is consistent).
    pub relative_spread: f64,
}

/// γ for a posed body mesh in the camera frame.
pub fn depth_gauge(
    body: &TriMesh,
    camera: &CameraIntrinsics,
    depth: &DepthMap,
) -> Result<DepthGauge, StageError> {
    let err = |message: String| StageError::input(StageId::Depth, message);
    if (depth.width, depth.height) != (camera.width, camera.height) {
        return Err(err(format!(
            "depth is {}×{} but the camera is {}×{}",
            depth.width, depth.height, camera.width, camera.height
        )));
    }
    let normals = body.vertex_normals();
    let mut ratios: Vec<f64> = body
        .positions
        .iter()
        .zip(&normals)
        .filter(|(v, n)| v.z > 0.0 && n.dot(-**v) > 0.0)
        .filter_map(|(v, _)| {
            let (u, w) = camera.pixel_of(*v)?;
            let d = depth.at(u, w)?;
            Some(f64::from(v.z) / f64::from(d))
        })
        .filter(|r| r.is_finite() && *r > 0.0)
        .collect();
    if ratios.len() < MIN_SAMPLES {
        return Err(err(format!(
            "only {} body vertices see valid depth (need {MIN_SAMPLES}): is the body in front of the camera and the depth map valid?",
            ratios.len()
        )));
    }
    let gamma = median(&mut ratios);
    let mut deviations: Vec<f64> = ratios.iter().map(|r| (r - gamma).abs()).collect();
    let relative_spread = median(&mut deviations) / gamma;
    Ok(DepthGauge { gamma, samples: ratios.len(), relative_spread })
}

/// The median of `values` (the upper middle for an even count); reorders them.
pub(crate) fn median(values: &mut [f64]) -> f64 {
    let mid = values.len() / 2;
    *values.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// `γ D`: the depth map in the body's metric gauge.
pub fn apply_gauge(depth: &DepthMap, gamma: f64) -> DepthMap {
    DepthMap {
        values_m: depth.values_m.iter().map(|&d| (f64::from(d) * gamma) as f32).collect(),
        ..depth.clone()
    }
}
