//! What a utility evaluation is asked to compute: the objective, the opacity, the ray budget
//! and the ray marcher.

use serde::{Deserialize, Serialize};

use crate::{ConfigError, CoreError};

/// Which ray marcher evaluates the utility: all give the same samples and equations, the SIMD
/// ones agree with each other bit for bit and with the scalar one to the last bits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, strum::EnumIter, strum::IntoStaticStr)]
#[strum(serialize_all = "lowercase")]
pub enum Backend {
    /// One ray at a time (the reference; always available).
    Scalar,
    /// Four rays per instruction (x86-64 with AVX2).
    Avx2,
    /// Eight rays per instruction (x86-64 with AVX-512F).
    Avx512,
}

impl Backend {
    /// The widest marcher this CPU can run (the variants are declared narrowest first).
    pub fn detect() -> Self {
        use strum::IntoEnumIterator;
        Backend::iter().rev().find(|b| b.is_available()).unwrap_or(Backend::Scalar)
    }

    /// Whether this CPU can run it.
    pub fn is_available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        return match self {
            Backend::Scalar => true,
            Backend::Avx2 => super::simd::avx2::available(),
            Backend::Avx512 => super::simd::avx512::available(),
        };
        #[cfg(not(target_arch = "x86_64"))]
        return self == Backend::Scalar;
    }

    /// Rays marched per call (1 for the scalar marcher).
    pub fn lanes(self) -> usize {
        match self {
            Backend::Scalar => 1,
            Backend::Avx2 => 4,
            Backend::Avx512 => 8,
        }
    }

    /// A short lower-case name (`scalar`, `avx2`, `avx512`).
    pub fn name(self) -> &'static str {
        self.into()
    }
}

/// How occupancy becomes opacity along a ray.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Opacity {
    /// α = p_o, as written in the paper.
    Raw,
    /// A steep sigmoid of p_o, as in the authors' released code, rescaled so that α(0) = 0,
    /// α(0.5) = 0.5 and α(1) = 1: α = (σ(k(p_o − ½)) − σ(−k/2)) / (σ(k/2) − σ(−k/2)).
    Sigmoid {
        /// Steepness k.
        steepness: f64,
    },
}

/// The quantity the planner maximises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// I_s(ξ): the summed gain in bits (paper Eq. 8).
    Sum,
    /// I_s(ξ) / number of rays: the mean gain per ray in bits, independent of image size.
    Mean,
    /// log(mean gain per ray), as in the authors' released code.
    LogMean,
}

/// What a view's utility counts: the paper's ray sum I_s, or the voxel gain G that counts each
/// ROI voxel once (see the `voxel_gain` module).
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    strum::IntoStaticStr,
    strum::EnumIter,
    strum::EnumString,
)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum), value(rename_all = "snake_case"))]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum GainMeasure {
    /// I_s(ξ) = Σ_r Σ_i T·H (paper Eq. 8): a voxel counts once per sample of every ray through it.
    #[default]
    RaySum,
    /// G(ξ) = Σ_v H(v)·(1 − exp(−S(v))): the expected entropy of the ROI voxels the view observes,
    /// a ray's visit of v spread trilinearly from points along it.
    VoxelGain,
    /// G with a ray's visit of v its transmittance-weighted length inside v (its chord): only the
    /// voxels a ray crosses are visited, as fusion marks them.
    VoxelGainChord,
}

impl GainMeasure {
    /// The name configuration files use (`ray_sum`, `voxel_gain`, `voxel_gain_chord`).
    pub fn name(self) -> &'static str {
        self.into()
    }

    /// Every measure's name, in declaration order.
    pub fn names() -> Vec<&'static str> {
        <Self as strum::IntoEnumIterator>::iter().map(Self::name).collect()
    }
}

/// Parameters of the ray-sampling utility.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UtilityConfig {
    /// Near bound t_n in metres.
    pub near_m: f64,
    /// Far bound t_f in metres.
    pub far_m: f64,
    /// Samples per ray N_r.
    pub samples_per_ray: usize,
    /// Cast one ray per `stride × stride` pixel block (1 = every pixel, the paper's setting).
    pub stride: u32,
    /// Occupancy → opacity mapping.
    pub opacity: Opacity,
    /// What is returned as `value` and differentiated.
    pub objective: Objective,
    /// Skip work that provably adds nothing (see module docs).
    pub prune: bool,
    /// With `prune`, stop a ray once its transmittance falls below this.
    pub transmittance_cutoff: f64,
}

impl Default for UtilityConfig {
    /// The default is the sigmoid opacity with k = 20: with α = p_o, free space that OctoMap
    /// clamps at p_o = 0.12 absorbs 12 % per sample, so 5 cm of already-observed air in front of
    /// the ROI hides it; the sigmoid makes observed free space nearly transparent (α(0.12) ≈ 6e-4)
    /// while unknown space still occludes (α(0.5) = 0.5). The objective is the paper's sum.
    fn default() -> Self {
        Self {
            near_m: 0.10,
            far_m: 0.75,
            samples_per_ray: 128,
            stride: 1,
            opacity: Opacity::Sigmoid { steepness: 20.0 },
            objective: Objective::Sum,
            prune: true,
            transmittance_cutoff: 1e-6,
        }
    }
}

impl UtilityConfig {
    /// Δt: the distance between neighbouring samples of a ray, metres.
    pub fn sample_spacing_m(&self) -> f64 {
        (self.far_m - self.near_m) / (self.samples_per_ray - 1) as f64
    }

    /// Checks ranges; the error names the field.
    pub fn validate(&self) -> Result<(), CoreError> {
        ConfigError::require_positive("near_m", self.near_m)?;
        ConfigError::require_above_m("far_m", self.far_m, "near_m", self.near_m)?;
        if self.samples_per_ray < 2 {
            return Err(ConfigError::new(
                "samples_per_ray",
                format!("must be at least 2, got {}", self.samples_per_ray),
            )
            .into());
        }
        if self.stride == 0 {
            return Err(ConfigError::new("stride", "must be at least 1").into());
        }
        if let Opacity::Sigmoid { steepness } = self.opacity {
            ConfigError::require_positive("opacity.steepness", steepness)?;
        }
        if !(0.0..1.0).contains(&self.transmittance_cutoff) {
            return Err(ConfigError::new(
                "transmittance_cutoff",
                format!("must lie in [0, 1), got {}", self.transmittance_cutoff),
            )
            .into());
        }
        Ok(())
    }
}
