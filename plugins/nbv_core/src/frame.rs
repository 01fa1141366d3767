//! Image buffers exchanged between the sensor, the detector and the fusion.

use serde::{Deserialize, Serialize};

/// A depth image: z-distance along the optical axis in metres, row-major.
///
/// 0 (or any value beyond the camera's range) means no return: nothing within the maximum range,
/// so the fusion marks free space along the pixel up to that range. NaN means the pixel could not
/// be measured (for example a surface nearer than the minimum range): the fusion skips it.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Depth per pixel in metres (0 = no return).
    pub depth_m: Vec<f32>,
}

impl DepthImage {
    /// An image with no returns.
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height, depth_m: vec![0.0; width as usize * height as usize] }
    }

    /// Depth at pixel (u, v) in metres.
    pub fn at(&self, u: u32, v: u32) -> f32 {
        self.depth_m[v as usize * self.width as usize + u as usize]
    }
}

/// The semantic label of one pixel as fused into the grid.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PixelLabel {
    /// Class (`None`: background).
    pub class: Option<crate::class::NodeClass>,
    /// Probability of that class (the detector's score).
    pub score: f32,
}

impl PixelLabel {
    /// A background pixel.
    pub const BACKGROUND: PixelLabel = PixelLabel { class: None, score: 0.0 };
}
