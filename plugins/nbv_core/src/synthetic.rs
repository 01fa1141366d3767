//! Analytic test scenes (spheres and a back wall) rendered without a physics engine.
//!
//! Used by the benches, `nbv bench` and tests, so that they measure the core on the same
//! frames everywhere: a 6 cm ROI 0.35 m in front of the camera, half hidden by "leaves" (spheres)
//! in front of it, with a stem and a wall behind.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::camera::{CameraIntrinsics, Viewpoint};
use crate::frame::DepthImage;
use crate::grid::{FusionParams, GridSpec, Roi, VoxelGrid};

/// A sphere in metres.
#[derive(Clone, Copy, Debug)]
pub struct Sphere {
    /// Centre in metres.
    pub centre_m: Vector3<f64>,
    /// Radius in metres.
    pub radius_m: f64,
}

/// Spheres in front of a vertical wall at x = `wall_x_m`.
#[derive(Clone, Debug)]
pub struct SyntheticScene {
    /// Occluders and targets.
    pub spheres: Vec<Sphere>,
    /// The wall plane's x coordinate in metres.
    pub wall_x_m: f64,
    /// The ROI.
    pub roi: Roi,
}

impl SyntheticScene {
    /// The benchmark scene: ROI at (0, 0, 1) m, camera side at −x.
    pub fn cluttered_roi() -> Self {
        let c = Vector3::new(0.0, 0.0, 1.0);
        let mut spheres = vec![Sphere { centre_m: c, radius_m: 0.012 }];
        // A ring of leaves 8–12 cm in front of the ROI, covering roughly half of it.
        for i in 0..6 {
            let a = i as f64 * 1.05;
            spheres.push(Sphere {
                centre_m: c + Vector3::new(-0.10 - 0.005 * i as f64, 0.03 * a.cos(), 0.03 * a.sin()),
                radius_m: 0.018,
            });
        }
        Self { spheres, wall_x_m: 0.12, roi: Roi { centre_m: c, edge_m: 0.06 } }
    }

    /// The paper's 0.3 × 0.3 × 0.7 m, 2 mm grid around this scene.
    pub fn paper_grid(&self) -> VoxelGrid {
        let spec = GridSpec::paper_default(self.roi.centre_m + Vector3::new(0.0, 0.0, 0.1));
        VoxelGrid::new(spec, self.roi, FusionParams::default()).expect("valid grid")
    }

    /// Euclidean distance to the first surface along a unit ray, if any.
    pub fn cast(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<f64> {
        let mut best = f64::INFINITY;
        for s in &self.spheres {
            let oc = o - s.centre_m;
            let b = oc.dot(d);
            let c = oc.norm_squared() - s.radius_m * s.radius_m;
            let disc = b * b - c;
            if disc >= 0.0 {
                let t = -b - disc.sqrt();
                if t > 0.0 && t < best {
                    best = t;
                }
            }
        }
        if d.x.abs() > 1e-12 {
            let t = (self.wall_x_m - o.x) / d.x;
            if t > 0.0 && t < best {
                best = t;
            }
        }
        best.is_finite().then_some(best)
    }

    /// Renders a z-depth image from `viewpoint` (all cores).
    pub fn render_depth(&self, camera: &CameraIntrinsics, viewpoint: &Viewpoint) -> DepthImage {
        let rot = viewpoint.rotation();
        let w = camera.width as usize;
        let mut img = DepthImage::new(camera.width, camera.height);
        img.depth_m.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
            for (u, px) in row.iter_mut().enumerate() {
                let ray = camera.pixel_ray(u as f64, v as f64);
                let n = ray.norm();
                let d = rot * (ray / n);
                if let Some(t) = self.cast(&viewpoint.camera_m, &d) {
                    let z = t / n;
                    if z >= camera.min_depth_m && z <= camera.max_depth_m {
                        *px = z as f32;
                    }
                }
            }
        });
        img
    }

    /// Viewpoints on an arc 0.35 m from the ROI, spread over `spread_rad` around −x.
    pub fn arc_views(&self, count: usize, spread_rad: f64) -> Vec<Viewpoint> {
        (0..count)
            .map(|i| {
                let a = if count > 1 { -spread_rad / 2.0 + spread_rad * i as f64 / (count - 1) as f64 } else { 0.0 };
                let cam = self.roi.centre_m + Vector3::new(-0.35 * a.cos(), 0.35 * a.sin(), 0.02);
                Viewpoint::new(cam, self.roi.centre_m)
            })
            .collect()
    }
}
