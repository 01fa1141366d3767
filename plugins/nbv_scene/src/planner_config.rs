//! The planner a trial runs, with its parameters: one typed value in the trial configuration.
//!
//! A trial file writes it as the planner's name, `"planner": "sampling"`, or as a one-key map
//! from the name to the planner's parameters, `"planner": {"gradient": {"max_step_m": 0.1}}`.
//! A name alone, and any field a map leaves out, take the planner's defaults; an unknown field
//! is an error, and [`PlannerConfig::validate`] names the offending field's path
//! (`planner.gradient.optimizer.step_size: must be a positive finite number, got NaN`).
//!
//! The parameter types live here, beside the trial configuration they are part of, rather than
//! in the planner crates, because those crates depend on this one; each planner plugin takes its
//! own parameters in its plugin struct.

use std::fmt;

use serde::de::{self, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};

use crate::ConfigError;

pub use nbv_core::utility::GainMeasure;

/// A planner and its parameters.
#[derive(Clone, Debug, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PlannerConfig {
    /// GradientNBV (paper §IV-D): ascent on the exact utility gradient, one call per view.
    Gradient(GradientParams),
    /// SamplingNBV (paper §V): the best of 10 local candidates, 10 calls per view.
    Sampling(SamplingParams),
    /// Random: one local candidate, no utility call.
    Random,
    /// ScreenedNBV: candidates ranked by the exact gradient, the best few checked by value.
    Screened(ScreenedParams),
    /// A fixed sweep across the camera region, looking at the ROI (no utility call).
    Scripted,
}

impl PlannerConfig {
    /// Every planner's name, as trial files and `--planner` write it.
    pub const NAMES: [&'static str; 5] = ["gradient", "sampling", "random", "screened", "scripted"];

    /// The planner's name.
    pub fn name(&self) -> &'static str {
        match self {
            PlannerConfig::Gradient(_) => "gradient",
            PlannerConfig::Sampling(_) => "sampling",
            PlannerConfig::Random => "random",
            PlannerConfig::Screened(_) => "screened",
            PlannerConfig::Scripted => "scripted",
        }
    }

    /// The planner called `name` with its default parameters.
    pub fn with_defaults(name: &str) -> Result<Self, ConfigError> {
        Ok(match name {
            "gradient" => PlannerConfig::Gradient(GradientParams::default()),
            "sampling" => PlannerConfig::Sampling(SamplingParams::default()),
            "random" => PlannerConfig::Random,
            "screened" => PlannerConfig::Screened(ScreenedParams::default()),
            "scripted" => PlannerConfig::Scripted,
            other => {
                return Err(ConfigError::new(
                    "planner",
                    format!("unknown planner {other:?} (expected one of {})", Self::NAMES.join(", ")),
                ))
            }
        })
    }

    /// The planner called `name` with `params` as written in a trial file (`null` = defaults);
    /// the result is validated.
    pub fn with_params(name: &str, params: &serde_json::Value) -> Result<Self, ConfigError> {
        let config = if params.is_null() {
            Self::with_defaults(name)?
        } else {
            let mut map = serde_json::Map::new();
            map.insert(name.to_string(), params.clone());
            serde_path_to_error::deserialize(serde_json::Value::Object(map)).map_err(|e| {
                let at = e.path().to_string();
                let at = if at == "." { String::new() } else { format!(".{at}") };
                ConfigError::new(format!("planner{at}"), e.inner().to_string())
            })?
        };
        config.validate()?;
        Ok(config)
    }

    /// Checks every parameter; the error names the field (`planner.screened.probes: …`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        match self {
            PlannerConfig::Gradient(p) => p.validate().map_err(|e| e.within("planner.gradient")),
            PlannerConfig::Screened(p) => p.validate().map_err(|e| e.within("planner.screened")),
            PlannerConfig::Sampling(_) | PlannerConfig::Random | PlannerConfig::Scripted => Ok(()),
        }
    }
}

/// Rewrites a trial configuration (JSON) written before the planner carried its parameters,
/// `"planner": "gradient", "planner_params": {…}`, into today's `"planner": {"gradient": {…}}`
/// (a bare name when there were no parameters), and a ScreenedNBV map written before it took an
/// `objective` into one with the ray sum it evaluated, so older results files and `--config`
/// files still read and replay. Returns whether anything changed; today's form is left alone.
pub fn upgrade_legacy_planner(config: &mut serde_json::Value) -> bool {
    let Some(map) = config.as_object_mut() else { return false };
    // ScreenedNBV evaluated the ray sum before it took an `objective`; a parameter map written
    // in full by such a version (every field, `rank_by_slope` the last one added) says so, while
    // a hand-written partial map takes today's default.
    if let Some(params) = map.get_mut("planner").and_then(|p| p.get_mut("screened")).and_then(|p| p.as_object_mut()) {
        if params.contains_key("rank_by_slope") && !params.contains_key("objective") {
            params.insert("objective".into(), serde_json::Value::String(GainMeasure::RaySum.name().into()));
            return true;
        }
    }
    let (Some(serde_json::Value::String(name)), true) =
        (map.get("planner").cloned(), map.contains_key("planner_params"))
    else {
        return false;
    };
    let params = map.remove("planner_params").unwrap_or(serde_json::Value::Null);
    let planner = if params.is_null() { serde_json::Value::String(name) } else { serde_json::json!({ name: params }) };
    map.insert("planner".into(), planner);
    true
}

impl Default for PlannerConfig {
    /// The embedded default trial's fixed sweep.
    fn default() -> Self {
        PlannerConfig::Scripted
    }
}

impl<'de> Deserialize<'de> for PlannerConfig {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct PlannerVisitor;

        impl<'de> Visitor<'de> for PlannerVisitor {
            type Value = PlannerConfig;

            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                write!(
                    f,
                    "a planner name ({}) or a one-key map from it to its parameters",
                    PlannerConfig::NAMES.join(", ")
                )
            }

            fn visit_str<E: de::Error>(self, name: &str) -> Result<PlannerConfig, E> {
                PlannerConfig::with_defaults(name).map_err(E::custom)
            }

            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<PlannerConfig, A::Error> {
                let Some(name) = map.next_key::<String>()? else {
                    return Err(de::Error::custom("a planner map needs one key, the planner's name"));
                };
                // The parameters are read as the variant's own type, so a misspelt field is
                // reported at its path (`planner.gradient.step_sise`).
                let config = match name.as_str() {
                    "gradient" => PlannerConfig::Gradient(map.next_value()?),
                    "screened" => PlannerConfig::Screened(map.next_value()?),
                    "sampling" => PlannerConfig::Sampling(map.next_value()?),
                    "random" | "scripted" => {
                        let params: serde_json::Value = map.next_value()?;
                        let empty = params.is_null() || params.as_object().is_some_and(|m| m.is_empty());
                        if !empty {
                            return Err(de::Error::custom(format!("planner {name} takes no parameters, got {params}")));
                        }
                        PlannerConfig::with_defaults(&name).map_err(de::Error::custom)?
                    }
                    other => return Err(de::Error::unknown_variant(other, &PlannerConfig::NAMES)),
                };
                if let Some(extra) = map.next_key::<String>()? {
                    return Err(de::Error::custom(format!("a planner map has one key; {extra:?} is a second")));
                }
                Ok(config)
            }
        }

        deserializer.deserialize_any(PlannerVisitor)
    }
}

/// How GradientNBV turns the gradient into a step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Optimizer {
    /// Plain gradient ascent on the mean gain per ROI ray with step size α (m² per bit).
    Ascent {
        /// α (paper: 0.065).
        step_size: f64,
    },
    /// Adam on −log(mean gain).
    Adam {
        /// Learning rate (authors' code: 0.03).
        learning_rate: f64,
        /// First-moment decay.
        beta1: f64,
        /// Second-moment decay.
        beta2: f64,
    },
}

/// GradientNBV's parameters (see the `planner_gradient` crate).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GradientParams {
    /// The optimiser.
    pub optimizer: Optimizer,
    /// Largest move of p_c, and of p_t, in one view, metres.
    pub max_step_m: f64,
    /// Halve the ascent's step size whenever the camera's step turns back; `false` keeps the
    /// paper's fixed α.
    pub settle: bool,
    /// What the ascent climbs: the paper's ray sum I_s, or the voxel gain G.
    pub objective: GainMeasure,
    /// Put the p_s = 0.5 prior also on unobserved voxels up to this far around the ROI, metres
    /// (the authors' released code: ±25 voxels, 0.05 m at the paper's 2 mm; 0: the ROI alone,
    /// as the paper writes),
    /// so a wholly hidden ROI still leaves a gradient towards the unknown space around it.
    pub prior_margin_m: f64,
}

impl Default for GradientParams {
    fn default() -> Self {
        Self {
            optimizer: Optimizer::Ascent { step_size: 0.065 },
            max_step_m: 0.15,
            settle: true,
            objective: GainMeasure::RaySum,
            prior_margin_m: 0.0,
        }
    }
}

impl GradientParams {
    /// Adam with the authors' learning rate.
    pub fn adam() -> Self {
        Self { optimizer: Optimizer::Adam { learning_rate: 0.03, beta1: 0.9, beta2: 0.999 }, ..Self::default() }
    }

    /// Checks every value; the error names the field's path inside the parameters.
    pub fn validate(&self) -> Result<(), ConfigError> {
        positive("max_step_m", self.max_step_m)?;
        if !(self.prior_margin_m.is_finite() && self.prior_margin_m >= 0.0) {
            return Err(ConfigError::new(
                "prior_margin_m",
                format!("must be a finite number ≥ 0, got {}", self.prior_margin_m),
            ));
        }
        match self.optimizer {
            Optimizer::Ascent { step_size } => positive("optimizer.step_size", step_size),
            Optimizer::Adam { learning_rate, beta1, beta2 } => {
                positive("optimizer.learning_rate", learning_rate)?;
                for (name, b) in [("beta1", beta1), ("beta2", beta2)] {
                    if !(0.0..1.0).contains(&b) {
                        return Err(ConfigError::new(
                            format!("optimizer.{name}"),
                            format!("must lie in [0, 1), got {b}"),
                        ));
                    }
                }
                Ok(())
            }
        }
    }
}

/// SamplingNBV's parameters (see the `planner_sampling` crate).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplingParams {
    /// What ranks the candidates: the paper's ray sum I_s (the default) or the voxel gain G.
    pub objective: GainMeasure,
}

/// ScreenedNBV's parameters (see the `planner_screened` crate).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScreenedParams {
    /// M: candidates drawn and screened per view (free: no utility call).
    pub candidates: usize,
    /// K: candidates checked by a value-only utility call per view.
    pub probes: usize,
    /// r: sampling radius around the current p_c and p_t, metres (SamplingNBV: 0.1).
    pub radius_m: f64,
    /// θ_min: least angle between the camera displacements of two probes, degrees.
    pub min_probe_angle_deg: f64,
    /// λ: weight of the camera's travel in the final choice, 1/m (0: gain alone).
    pub travel_weight_per_m: f64,
    /// Keep the current view when its own I_s (known from the gradient call) beats every probe.
    pub stay_when_best: bool,
    /// Make GradientNBV's own step (α = 0.065 on the mean gain per ROI ray, capped at r) the
    /// first probe, so the value check chooses between the gradient's short step and the best
    /// screened candidate in another direction.
    pub gradient_probe: bool,
    /// Rank candidates by a quadratic model g·δ − ½ (‖g‖ / L) ‖δ‖² instead of the first-order
    /// g·δ, with the trust length L (metres) learned during the trial from where the quadratic
    /// through each past probe's gains peaked.
    pub curvature_model: bool,
    /// Shorten the chosen probe's step to where the quadratic through I_s(ξ₀), the gradient's
    /// slope along the step and the probe's I_s peaks, when that lies inside the step (at most
    /// halving it): a line search on the numbers the three calls already gave.
    pub line_search: bool,
    /// Rank candidates whose line of sight from p_c to p_t is cut off before the ROI by a voxel
    /// the map holds occupied (p_o > ½) after every clear one: one ray per candidate through
    /// the map, no utility call.
    pub occlusion_screen: bool,
    /// Add to each candidate's prediction the change of I_s(ξ₀) with the solid angle the ROI
    /// fills, I_s(ξ₀) ((r₀ / r_i)² − 1), r the camera's distance to the current target p_t.
    pub range_model: bool,
    /// Rank candidates by the predicted slope g·δ / ‖δ‖ (bits per metre of ξ) instead of the
    /// predicted gain g·δ: the gradient says which way, not how far.
    pub rank_by_slope: bool,
    /// What the gradient, the probes and the stay rule evaluate: the voxel gain G (the default)
    /// or the paper's ray sum I_s.
    pub objective: GainMeasure,
}

impl Default for ScreenedParams {
    fn default() -> Self {
        Self {
            candidates: 16,
            probes: 2,
            radius_m: 0.1,
            min_probe_angle_deg: 60.0,
            travel_weight_per_m: 0.0,
            stay_when_best: false,
            gradient_probe: false,
            curvature_model: false,
            line_search: false,
            occlusion_screen: false,
            range_model: false,
            rank_by_slope: false,
            objective: GainMeasure::VoxelGain,
        }
    }
}

impl ScreenedParams {
    /// Checks every value; the error names the field's path inside the parameters.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.probes == 0 || self.probes > self.candidates {
            return Err(ConfigError::new(
                "probes",
                format!("must lie in 1..=candidates ({}), got {}", self.candidates, self.probes),
            ));
        }
        positive("radius_m", self.radius_m)?;
        if !(0.0..=180.0).contains(&self.min_probe_angle_deg) {
            return Err(ConfigError::new(
                "min_probe_angle_deg",
                format!("must lie in [0, 180], got {}", self.min_probe_angle_deg),
            ));
        }
        if !(self.travel_weight_per_m.is_finite() && self.travel_weight_per_m >= 0.0) {
            return Err(ConfigError::new(
                "travel_weight_per_m",
                format!("must be a finite number ≥ 0, got {}", self.travel_weight_per_m),
            ));
        }
        Ok(())
    }
}

fn positive(field: &str, x: f64) -> Result<(), ConfigError> {
    if x.is_finite() && x > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(field, format!("must be a positive finite number, got {x}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(json: &str) -> Result<PlannerConfig, String> {
        let mut de = serde_json::Deserializer::from_str(json);
        serde_path_to_error::deserialize(&mut de).map_err(|e| format!("{}: {}", e.path(), e.inner()))
    }

    #[test]
    fn a_name_or_a_map_of_parameters() {
        assert_eq!(read(r#""sampling""#).unwrap(), PlannerConfig::Sampling(SamplingParams::default()));
        assert_eq!(
            read(r#"{"sampling": {"objective": "voxel_gain"}}"#).unwrap(),
            PlannerConfig::Sampling(SamplingParams { objective: GainMeasure::VoxelGain })
        );
        assert_eq!(read(r#""gradient""#).unwrap(), PlannerConfig::Gradient(GradientParams::default()));
        assert_eq!(
            read(r#"{"gradient": {"max_step_m": 0.1}}"#).unwrap(),
            PlannerConfig::Gradient(GradientParams { max_step_m: 0.1, ..GradientParams::default() })
        );
        assert_eq!(read(r#"{"random": {}}"#).unwrap(), PlannerConfig::Random);
        // Parameters written before `settle` existed read as settling.
        let old = read(r#"{"gradient": {"optimizer": {"kind": "ascent", "step_size": 0.065}, "max_step_m": 0.15}}"#);
        assert_eq!(old.unwrap(), PlannerConfig::Gradient(GradientParams::default()));
        for p in [
            PlannerConfig::Gradient(GradientParams::adam()),
            PlannerConfig::Screened(ScreenedParams { stay_when_best: true, ..ScreenedParams::default() }),
            PlannerConfig::Scripted,
        ] {
            assert_eq!(read(&serde_json::to_string(&p).unwrap()).unwrap(), p, "round trip");
        }
    }

    #[test]
    fn legacy_planner_fields_are_upgraded() {
        let mut old = serde_json::json!({"views": 5, "planner": "gradient", "planner_params": {"max_step_m": 0.1}});
        assert!(upgrade_legacy_planner(&mut old));
        assert_eq!(old, serde_json::json!({"views": 5, "planner": {"gradient": {"max_step_m": 0.1}}}));
        let mut bare = serde_json::json!({"planner": "sampling", "planner_params": null});
        assert!(upgrade_legacy_planner(&mut bare));
        assert_eq!(bare, serde_json::json!({"planner": "sampling"}));
        let mut today = serde_json::json!({"planner": {"gradient": {}}, "planner_params": 1});
        assert!(!upgrade_legacy_planner(&mut today), "today's form, even with a stray key, is left to the parser");
        // A ScreenedNBV map written in full before `objective` existed evaluated the ray sum.
        let mut full = serde_json::to_value(ScreenedParams::default()).unwrap();
        full.as_object_mut().unwrap().remove("objective");
        let mut old_screened = serde_json::json!({"planner": {"screened": full}});
        assert!(upgrade_legacy_planner(&mut old_screened));
        let upgraded: PlannerConfig = serde_json::from_value(old_screened["planner"].clone()).unwrap();
        assert_eq!(
            upgraded,
            PlannerConfig::Screened(ScreenedParams { objective: GainMeasure::RaySum, ..ScreenedParams::default() })
        );
        let mut partial = serde_json::json!({"planner": {"screened": {"probes": 3}}});
        assert!(!upgrade_legacy_planner(&mut partial), "a hand-written partial map takes today's default");
    }

    #[test]
    fn mistakes_name_the_field() {
        let typo = read(r#"{"gradient": {"step_sise": 0.5}}"#).unwrap_err();
        assert!(typo.starts_with("gradient.step_sise: unknown field `step_sise`"), "{typo}");
        assert!(read(r#""gradiant""#).unwrap_err().contains("unknown planner \"gradiant\""));
        assert!(read(r#"{"random": {"candidates": 20}}"#).unwrap_err().contains("takes no parameters"));
        let objective = read(r#"{"sampling": {"objective": "voxel_gian"}}"#).unwrap_err();
        assert!(objective.starts_with("sampling.objective: unknown variant `voxel_gian`"), "{objective}");
        assert!(read(r#"{"gradient": {}, "random": {}}"#).unwrap_err().contains("second"));
        let nan = PlannerConfig::Gradient(GradientParams {
            optimizer: Optimizer::Ascent { step_size: f64::NAN },
            ..GradientParams::default()
        });
        assert_eq!(
            nan.validate().unwrap_err().to_string(),
            "planner.gradient.optimizer.step_size: must be a positive finite number, got NaN"
        );
        let probes = PlannerConfig::with_params("screened", &serde_json::json!({"probes": 0})).unwrap_err().to_string();
        assert!(probes.starts_with("planner.screened.probes: must lie in 1..=candidates"), "{probes}");
        let adam = PlannerConfig::with_params(
            "gradient",
            &serde_json::json!({"optimizer": {"kind": "adam", "learning_rate": 0.03, "beta1": 1.0, "beta2": 0.9}}),
        )
        .unwrap_err();
        assert_eq!(adam.field, "planner.gradient.optimizer.beta1", "{adam}");
        let nested =
            PlannerConfig::with_params("gradient", &serde_json::json!({"optimizer": {"kind": "ascent"}})).unwrap_err();
        assert!(nested.to_string().starts_with("planner.gradient.optimizer: missing field `step_size`"), "{nested}");
    }
}
