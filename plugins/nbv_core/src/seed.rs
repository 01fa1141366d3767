//! Seeds of every random stream in a trial, all derived from the experiment seed by one scheme.
//!
//! A stream's seed is the XOR of its inputs, each multiplied (wrapping) by a constant of its own:
//! [`mix`]`(&[(parent, M₁), (index, M₂), (tag, 1)])`. The constants are odd 64-bit values with
//! well-spread bits (the golden ratio's 2⁶⁴·φ⁻¹ and the mixers of SplitMix64, xxHash and
//! Murmur3), so multiplying by one is a bijection of `u64` and small indices land far apart. The
//! seed then goes to `ChaCha8Rng::seed_from_u64`, which expands it with PCG32, so neighbouring
//! seeds give unrelated streams; what the scheme must guarantee is that two different streams
//! never get the same seed, which `tests::no_two_streams_of_an_experiment_share_a_seed` checks
//! over two experiment seeds' worth of trials, views and image rows.
//!
//! The derivation tree (each stream draws from its own generator, so adding draws to one never
//! shifts another):
//!
//! ```text
//! experiment seed ─┬─ experiment_trial(kind, trial)   scene placement and start of a trial
//!                  ├─ plant(stage)                     a preset plant's geometry
//!                  └─ trial(trial) ─┬─ planner(tag)    a planner's candidates
//!                                   ├─ depth_noise_frame(view) ── depth_noise_row(row)
//!                                   ├─ detector ── detector_frame(frame)
//!                                   └─ ground_truth_points        the F1 reference cloud
//! ```

/// 2⁶⁴ / φ, the golden-ratio multiplier (Fibonacci hashing).
const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;
/// SplitMix64's first mixing multiplier.
const SPLITMIX_1: u64 = 0xBF58_476D_1CE4_E5B9;
/// xxHash64's second prime.
const XXH_PRIME_2: u64 = 0xC2B2_AE3D_27D4_EB4F;
/// A multiplier from L'Ecuyer's tables of 64-bit LCG multipliers.
const LCG_MULTIPLIER: u64 = 0xD134_2543_DE82_EF95;
/// SplitMix64-style odd constant.
const ROW_MULTIPLIER: u64 = 0xA24B_AED4_963E_E407;
/// Marsaglia's xorshift64* multiplier.
const XORSHIFT_STAR: u64 = 0x2545_F491_4F6C_DD1D;

/// XOR of `value × multiplier` (wrapping) over `terms`: the one mixing step of the scheme.
#[inline]
pub const fn mix(terms: &[(u64, u64)]) -> u64 {
    let mut out = 0u64;
    let mut i = 0;
    while i < terms.len() {
        out ^= terms[i].0.wrapping_mul(terms[i].1);
        i += 1;
    }
    out
}

/// The stream that places trial `trial`'s scene and start; `experiment_tag` tells the
/// experiments apart (see [`OCCLUSION_EXPERIMENT`], [`NODES_EXPERIMENT`]).
pub const fn experiment_trial(experiment_seed: u64, experiment_tag: u64, trial: u64) -> u64 {
    mix(&[(experiment_seed, GOLDEN), (experiment_tag, 1), (trial, SPLITMIX_1)])
}

/// Tag of the occlusion experiment's trial streams ("OCCL").
pub const OCCLUSION_EXPERIMENT: u64 = 0x4F43_434C;
/// Tag of the node experiment's trial streams ("NODE").
pub const NODES_EXPERIMENT: u64 = 0x4E4F_4445;
/// Tag of the whole-plant scan experiment's streams ("PLNT"): a scan's seed is
/// `experiment_trial(seed, PLANTS_EXPERIMENT, scan)`.
pub const PLANTS_EXPERIMENT: u64 = 0x504C_4E54;

/// Experiment seeds are below this (2²⁰): [`trial`] puts the trial index at bit 20 and up, so a
/// seed with a bit there would give one of its trials the trial seed of another experiment
/// seed's trial (seed 2²⁰'s trial 0 is seed 0's trial 1), and the two would draw the same
/// numbers. Below it, no two (seed, trial) pairs share a trial seed.
pub const EXPERIMENT_SEED_LIMIT: u64 = 1 << 20;

/// The trial seed of trial `trial`: every stream inside the trial derives from it. The trial
/// index goes to bits 20 and up, so trials below 2⁴⁴ of one experiment seed never share one,
/// nor do those of two experiment seeds below [`EXPERIMENT_SEED_LIMIT`].
pub const fn trial(experiment_seed: u64, trial: u64) -> u64 {
    mix(&[(experiment_seed, 1), (trial, 1 << 20)])
}

/// The stream that grows a preset plant of growth stage `stage`.
pub const fn plant(plant_seed: u64, stage: u64) -> u64 {
    mix(&[(plant_seed, 1), (stage, GOLDEN)])
}

/// A planner's own candidate stream, so planners never share (and perturb) each other's draws;
/// `planner_tag` is the planner's constant, which its crate owns (SamplingNBV's is "SAMP",
/// `0x5341_4D50`); [`first_shared_seed`] checks a set of tags against the scheme.
pub const fn planner(trial_seed: u64, planner_tag: u64) -> u64 {
    mix(&[(trial_seed, LCG_MULTIPLIER), (planner_tag, 1)])
}

/// Tag of `nbv diagnose`'s candidate draws (a stream of its own, so diagnosing a trial never
/// changes what its planner draws).
pub const DIAGNOSE_CANDIDATES: u64 = 0x4449_4147;

/// The depth noise of the frame sensed at view `view` (0 = the start view).
pub const fn depth_noise_frame(trial_seed: u64, view: u64) -> u64 {
    mix(&[(trial_seed, GOLDEN), (view + 1, XXH_PRIME_2), (1, 1)])
}

/// The depth noise of image row `row` of a frame (rows are rendered in parallel, each from its
/// own stream, so the frame is the same on any number of threads).
pub const fn depth_noise_row(frame_seed: u64, row: u64) -> u64 {
    mix(&[(frame_seed, 1), (row, ROW_MULTIPLIER)])
}

/// The simulated detector's seed.
pub const fn detector(trial_seed: u64) -> u64 {
    mix(&[(trial_seed, 1), (0xDE7E, 1)])
}

/// The detector's draws (scores, class confusion, mask edges) on frame `frame`.
pub const fn detector_frame(detector_seed: u64, frame: u64) -> u64 {
    mix(&[(detector_seed, 1), (frame, XORSHIFT_STAR)])
}

/// The surface points sampled as the F1 ground truth around the target node.
pub const fn ground_truth_points(trial_seed: u64) -> u64 {
    mix(&[(trial_seed, 1), (0x6774, 1)])
}

/// The first seed two streams of one experiment seed share, named, or `None`: every seed a full
/// run of both experiments draws from with these planner tags (besides [`DIAGNOSE_CANDIDATES`]),
/// over `trials` trials of 21 frames each (the occlusion experiment's 20 views after the
/// start), the L515's 540 noise rows per frame, one detector stream per frame, the ground
/// truth's and the plants'. A shared seed would make two streams draw the same numbers.
pub fn first_shared_seed(experiment_seed: u64, trials: u64, planner_tags: &[(&str, u64)]) -> Option<String> {
    let mut seen: std::collections::HashMap<u64, String> =
        std::collections::HashMap::with_capacity(trials as usize * 11_400 + 16);
    let mut add = |seed: u64, what: String| -> Option<String> {
        seen.insert(seed, what.clone()).map(|first| format!("seed {seed:#x} of {what} is also that of {first}"))
    };
    for stage in 1..=8 {
        if let Some(clash) = add(plant(experiment_seed, stage), format!("plant stage {stage}")) {
            return Some(clash);
        }
    }
    let diagnose = [("diagnose", DIAGNOSE_CANDIDATES)];
    for t in 0..trials {
        for (name, tag) in
            [("occlusion", OCCLUSION_EXPERIMENT), ("nodes", NODES_EXPERIMENT), ("plants", PLANTS_EXPERIMENT)]
        {
            if let Some(clash) = add(experiment_trial(experiment_seed, tag, t), format!("{name} trial {t} placement")) {
                return Some(clash);
            }
        }
        let ts = trial(experiment_seed, t);
        for (name, tag) in planner_tags.iter().chain(diagnose.iter()) {
            if let Some(clash) = add(planner(ts, *tag), format!("trial {t} {name} planner")) {
                return Some(clash);
            }
        }
        if let Some(clash) = add(ground_truth_points(ts), format!("trial {t} ground truth")) {
            return Some(clash);
        }
        let det = detector(ts);
        for view in 0..21u64 {
            if let Some(clash) = add(detector_frame(det, view), format!("trial {t} detector frame {view}")) {
                return Some(clash);
            }
            let frame = depth_noise_frame(ts, view);
            for row in 0..540u64 {
                if let Some(clash) = add(depth_noise_row(frame, row), format!("trial {t} view {view} row {row}")) {
                    return Some(clash);
                }
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_multiplier_is_odd_so_each_term_is_a_bijection() {
        for m in [GOLDEN, SPLITMIX_1, XXH_PRIME_2, LCG_MULTIPLIER, ROW_MULTIPLIER, XORSHIFT_STAR] {
            assert_eq!(m & 1, 1, "{m:#x}");
        }
    }

    /// The scheme's guarantee over two experiment seeds, with four-letter planner tags like
    /// the planner crates' ("SAMP", "RAND", "SCRN"); the app's registry test checks its own.
    #[test]
    fn no_two_streams_of_an_experiment_share_a_seed() {
        let tags = [("sampling", 0x5341_4D50), ("random", 0x5241_4E44), ("screened", 0x5343_524E)];
        for experiment_seed in [0u64, 1] {
            assert_eq!(first_shared_seed(experiment_seed, 288, &tags), None, "experiment seed {experiment_seed}");
        }
        // The check does find a clash: two planners with one tag.
        let clash = first_shared_seed(0, 1, &[("a", 5), ("b", 5)]).expect("a shared tag is found");
        assert!(clash.contains("b planner") && clash.contains("a planner"), "{clash}");
    }

    #[test]
    fn mix_is_the_xor_of_the_products() {
        assert_eq!(mix(&[]), 0);
        assert_eq!(mix(&[(3, 5), (7, 1)]), 15 ^ 7);
        assert_eq!(trial(5, 2), 5 ^ (2 << 20));
        // The limit is where two experiment seeds' trials start to share a seed.
        assert_eq!(trial(EXPERIMENT_SEED_LIMIT, 0), trial(0, 1));
        assert_ne!(trial(EXPERIMENT_SEED_LIMIT - 1, 0), trial(0, 1));
    }
}
