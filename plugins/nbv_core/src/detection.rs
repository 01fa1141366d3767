//! Instance masks from a node detector and their 3D localisation (paper §IV-A).

use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::CameraIntrinsics;
use crate::class::NodeClass;
use crate::frame::{DepthImage, PixelLabel};
use crate::tracker::Detection3d;

/// One detected node instance, as a learned instance-segmentation model reports it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InstanceMask {
    /// Detected class.
    pub class: NodeClass,
    /// Confidence in [0, 1].
    pub score: f32,
    /// Row-major pixel indices covered by the mask.
    pub pixels: Vec<u32>,
}

/// Per-pixel labels for fusion: each masked pixel gets its instance's class and score (the
/// highest-scoring instance wins where masks overlap); all other pixels are background.
pub fn label_image(pixel_count: usize, masks: &[InstanceMask]) -> Vec<PixelLabel> {
    let mut labels = vec![PixelLabel::BACKGROUND; pixel_count];
    for m in masks {
        for &p in &m.pixels {
            let l = &mut labels[p as usize];
            if l.class.is_none() || m.score > l.score {
                *l = PixelLabel { class: Some(m.class), score: m.score };
            }
        }
    }
    labels
}

/// 3D position of a mask: the mean of its back-projected points; its uncertainty the variance of
/// those points along the viewing direction. `None` when fewer than `min_points` pixels have depth.
pub fn localize_mask(
    mask: &InstanceMask,
    depth: &DepthImage,
    intrinsics: &CameraIntrinsics,
    pose: &Isometry3<f64>,
    min_points: usize,
) -> Option<Detection3d> {
    let w = depth.width;
    let points: Vec<Vector3<f64>> = mask
        .pixels
        .iter()
        .filter_map(|&p| {
            let z = depth.depth_m[p as usize] as f64;
            (z.is_finite() && z > 0.0).then(|| {
                let ray = intrinsics.pixel_ray((p % w) as f64, (p / w) as f64);
                (pose * Point3::from(ray * z)).coords
            })
        })
        .collect();
    if points.len() < min_points.max(1) {
        return None;
    }
    let n = points.len() as f64;
    let mean = points.iter().sum::<Vector3<f64>>() / n;
    let view_dir = (mean - pose.translation.vector).normalize();
    let along: Vec<f64> = points.iter().map(|p| (p - mean).dot(&view_dir)).collect();
    let variance = along.iter().map(|a| a * a).sum::<f64>() / n;
    Some(Detection3d {
        position_m: mean,
        variance_along_view_m2: variance,
        view_dir,
        class: mask.class,
        score: mask.score as f64,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Viewpoint;

    #[test]
    fn a_flat_mask_localizes_at_its_depth() {
        let k = CameraIntrinsics::realsense_l515().downscaled(10);
        let vp = Viewpoint::new(Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0));
        let mut depth = DepthImage::new(k.width, k.height);
        let mut pixels = Vec::new();
        for v in 22..32 {
            for u in 43..53 {
                let p = v * k.width + u;
                depth.depth_m[p as usize] = 0.4;
                pixels.push(p);
            }
        }
        let mask = InstanceMask { class: NodeClass::Leaf, score: 0.9, pixels };
        let d = localize_mask(&mask, &depth, &k, &vp.pose(), 5).unwrap();
        assert!((d.position_m.x - 0.4).abs() < 1e-6);
        assert!(d.variance_along_view_m2 < 1e-6);
        let labels = label_image(k.pixel_count(), &[mask]);
        assert_eq!(labels.iter().filter(|l| l.class == Some(NodeClass::Leaf)).count(), 100);
    }
}
