//! `nbv bench`: the core's figures on this machine, as one JSON line.

use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use nalgebra::Vector3;
use serde::Serialize;

use nbv_core::prelude::*;
use nbv_core::synthetic::SyntheticScene;

use crate::planners::{PlannerRegistry, PlannerRegistryExt};

/// Options of `nbv bench`.
#[derive(Args, Debug, Clone)]
pub struct BenchArgs {
    /// Repetitions per measurement (the median is reported).
    #[arg(long, default_value_t = 7)]
    pub repeat: usize,
    /// Instead of the kernels, where whole trials spend their time: a GradientNBV, a SamplingNBV
    /// and a ScreenedNBV trial (stage6, its middle node, seed 0, 5 views) on one core, as a sweep
    /// runs them, each as a table of pipeline stages, with this CPU and its render_by_rays_ms.
    #[arg(long)]
    pub trials: bool,
    /// Also write the figures, as a table naming this CPU and its SIMD width, between the
    /// `<!-- nbv report: bench begin/end -->` markers of this Markdown file (the README's); with
    /// --trials, the stage tables between the `stage-profile` markers.
    #[arg(long, value_name = "PATH.md")]
    pub readme: Option<std::path::PathBuf>,
}

#[derive(Serialize)]
struct BenchReport {
    /// Median time to fuse one 960 × 540 frame into the 150 × 150 × 350 grid, ms.
    fuse_ms: f64,
    /// Median over repeats of the mean time per view to fuse, in order into a fresh grid, the
    /// frames of a GradientNBV trial (stage6, its middle node, seed 0, 5 views; as
    /// `--trials` runs it), rendered with the trial's depth noise, ms.
    fuse_trial_view_ms: f64,
    /// Median time of utility + gradient, 960 × 540 rays × 128 samples, pruned, ms.
    utility_ms: f64,
    /// The ray marcher this CPU runs (`avx512`, `avx2` or `scalar`), see `Backend`.
    utility_backend: &'static str,
    /// `utility_ms` with the one-ray-at-a-time reference marcher, ms.
    utility_scalar_ms: f64,
    /// Median time of the value alone (no gradient), as SamplingNBV and the per-view record use it, ms.
    utility_value_ms: f64,
    /// Time of the dense (unpruned) reference evaluation, ms.
    utility_dense_ms: f64,
    /// |pruned − dense| / dense of the utility value.
    utility_rel_err: f64,
    /// Cosine between pruned and dense gradients.
    gradient_cosine: f64,
    /// Median time of utility + gradient with one ray per 8 × 8 pixels, ms.
    utility_stride8_ms: f64,
    /// Relative error of the stride-8 estimate against the dense value.
    utility_stride8_rel_err: f64,
    /// Median time of the voxel gain G + gradient on the same view, ms.
    voxel_gain_ms: f64,
    /// Median time of G's value alone, ms.
    voxel_gain_value_ms: f64,
    /// `voxel_gain_ms / utility_ms`: G + gradient against I_s + gradient on the same view.
    voxel_gain_cost_ratio: f64,
    /// |pruned − dense| / dense of G.
    voxel_gain_rel_err: f64,
    /// Median time of G with the chord visits (`voxel_gain_chord`) + gradient on the same view, ms.
    voxel_gain_chord_ms: f64,
    /// Median time of that G's value alone, ms.
    voxel_gain_chord_value_ms: f64,
    /// `voxel_gain_chord_ms / utility_ms`.
    voxel_gain_chord_cost_ratio: f64,
    /// The chord G's value over the trilinear G's on the same view.
    voxel_gain_chord_over_trilinear: f64,
    /// Resident bytes of the default grid with its fusion scratch, after fusing a frame.
    grid_bytes: usize,
    /// Median time to render a 960 × 540 RGB-D frame of preset stage4 (depth buffer), ms.
    render_ms: f64,
    /// The same frame by casting one ray per pixel (the reference renderer), ms.
    render_by_rays_ms: f64,
    /// Rays marched by the pruned evaluation (of 518 400).
    utility_rays_marched: usize,
    /// Samples evaluated by the pruned evaluation.
    utility_samples: u64,
    /// Wall time of the default `nbv scan` (stage6, seed 0, 32 views, ScreenedNBV, recording
    /// off) on one core, seconds.
    scan_s: f64,
    /// Peak resident memory of that scan, MB: the process's peak, reset before it runs (Linux;
    /// `null` where the peak cannot be read or reset).
    scan_peak_rss_mb: Option<f64>,
    /// Threads used (rayon).
    threads: usize,
}

/// Runs the default `nbv scan` on one core, recording off: its wall time (seconds) and the
/// process's peak resident memory during it (MB), which is reset first through
/// `/proc/self/clear_refs` so that it is the scan's.
fn bench_scan(registry: &PlannerRegistry) -> Result<(f64, Option<f64>)> {
    use clap::Parser;
    #[derive(Parser)]
    struct Defaults {
        #[command(flatten)]
        args: crate::options::ScanArgs,
    }
    let args = Defaults::parse_from(["nbv"]).args;
    let (config, settings) = args.config(registry)?;
    let local = Some(registry.default_choice(&config.planner.name));
    let peak_reset = std::fs::write("/proc/self/clear_refs", "5").is_ok();
    let options = crate::trial::scan::ScanRunOptions {
        record: crate::trial::RecordTarget::None,
        log_images: false,
        profile: false,
        single_threaded: true,
    };
    let started = Instant::now();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    crate::trial::scan::run_scan(config, settings, local, &options, stop)?;
    let scan_s = started.elapsed().as_secs_f64();
    let rss = crate::trial::scan::peak_rss_bytes().filter(|_| peak_reset).map(|b| b as f64 / 1e6);
    Ok((scan_s, rss))
}

fn median_ms(repeat: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..repeat.max(1))
        .map(|_| {
            let s = Instant::now();
            f();
            s.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

/// Runs the measurements, the trials' with `registry`'s planners, and prints the JSON line.
pub fn run(registry: &PlannerRegistry, args: BenchArgs) -> Result<()> {
    if args.trials {
        return profile_trials(registry, &args);
    }
    // First, so that the process's peak memory is the scan's.
    let (scan_s, scan_peak_rss_mb) = bench_scan(registry)?;
    let scene = SyntheticScene::cluttered_roi();
    let camera = CameraIntrinsics::realsense_l515();
    let view = scene.arc_views(1, 0.0)[0];
    let depth = scene.render_depth(&camera, &view);
    let mut grid = scene.paper_grid();
    let fuse_ms = median_ms(args.repeat, || {
        fuse_depth(&mut grid, &camera, &view.pose(), &depth, None).expect("fusion");
    });
    // Resident after fusing, so the per-pixel scratch is counted too.
    let grid_bytes = grid.resident_bytes();

    let mut grid = scene.paper_grid();
    for v in scene.arc_views(3, 1.2) {
        let d = scene.render_depth(&camera, &v);
        fuse_depth(&mut grid, &camera, &v.pose(), &d, None)?;
    }
    let probe = Viewpoint::new(Vector3::new(-0.33, 0.1, 1.05), scene.roi.centre_m);
    let cfg = UtilityConfig::default();
    let mut pruned = None;
    let utility_ms = median_ms(args.repeat, || {
        pruned = Some(UtilityRequest::new(&grid, &camera, &probe, &cfg).evaluate().expect("utility").utility)
    });
    let pruned = pruned.expect("ran");
    let utility_scalar_ms = median_ms(args.repeat, || {
        UtilityRequest::new(&grid, &camera, &probe, &cfg).with_backend(Backend::Scalar).evaluate().expect("utility");
    });
    let utility_value_ms = median_ms(args.repeat, || {
        UtilityRequest::new(&grid, &camera, &probe, &cfg).value_only().evaluate().expect("utility");
    });
    let dense_cfg = UtilityConfig { prune: false, ..cfg };
    let mut dense = None;
    let utility_dense_ms = median_ms(1, || {
        dense = Some(UtilityRequest::new(&grid, &camera, &probe, &dense_cfg).evaluate().expect("utility").utility)
    });
    let dense = dense.expect("ran");
    let strided_cfg = UtilityConfig { stride: 8, ..cfg };
    let mut strided = None;
    let utility_stride8_ms = median_ms(args.repeat, || {
        strided = Some(UtilityRequest::new(&grid, &camera, &probe, &strided_cfg).evaluate().expect("utility").utility)
    });
    let strided = strided.expect("ran");
    let dot: f64 = (0..6).map(|k| pruned.gradient[k] * dense.gradient[k]).sum();
    fn voxel_gain<'a>(
        grid: &'a VoxelGrid,
        camera: &'a CameraIntrinsics,
        probe: &'a Viewpoint,
        cfg: &'a UtilityConfig,
    ) -> UtilityRequest<'a> {
        UtilityRequest::new(grid, camera, probe, cfg).with_measure(GainMeasure::VoxelGain)
    }
    let chord = |cfg| voxel_gain(&grid, &camera, &probe, cfg).with_measure(GainMeasure::VoxelGainChord);
    let mut gain = None;
    let voxel_gain_ms = median_ms(args.repeat, || {
        gain = Some(voxel_gain(&grid, &camera, &probe, &cfg).evaluate().expect("voxel gain").utility)
    });
    let gain = gain.expect("ran");
    let voxel_gain_value_ms = median_ms(args.repeat, || {
        voxel_gain(&grid, &camera, &probe, &cfg).value_only().evaluate().expect("voxel gain");
    });
    let gain_dense =
        voxel_gain(&grid, &camera, &probe, &dense_cfg).value_only().evaluate().expect("voxel gain").utility;
    let mut chord_gain = None;
    let voxel_gain_chord_ms = median_ms(args.repeat, || {
        chord_gain = Some(chord(&cfg).evaluate().expect("voxel gain").utility);
    });
    let chord_gain = chord_gain.expect("ran");
    let voxel_gain_chord_value_ms = median_ms(args.repeat, || {
        chord(&cfg).value_only().evaluate().expect("voxel gain");
    });

    let truth = nbv_sim::scene::SceneTruth::build(&nbv_sim::config::TrialConfig::default_plant())?;
    let render_ms = median_ms(args.repeat, || {
        nbv_sim::sensor::render_frame(&truth.raycaster, &camera, &truth.start_view.pose(), &Default::default(), 1);
    });
    let render_by_rays_ms = render_by_rays_ms(&truth, &camera, args.repeat);
    let fuse_trial_view_ms = fuse_trial_view_ms(registry, args.repeat)?;

    let report = BenchReport {
        fuse_ms,
        fuse_trial_view_ms,
        utility_backend: Backend::detect().name(),
        utility_scalar_ms,
        utility_ms,
        utility_value_ms,
        utility_dense_ms,
        utility_rel_err: ((pruned.value - dense.value) / dense.value).abs(),
        gradient_cosine: dot / (pruned.gradient_norm() * dense.gradient_norm()),
        utility_stride8_ms,
        utility_stride8_rel_err: ((strided.value - dense.value) / dense.value).abs(),
        voxel_gain_ms,
        voxel_gain_value_ms,
        voxel_gain_cost_ratio: voxel_gain_ms / utility_ms,
        voxel_gain_rel_err: ((gain.value - gain_dense.value) / gain_dense.value).abs(),
        voxel_gain_chord_ms,
        voxel_gain_chord_value_ms,
        voxel_gain_chord_cost_ratio: voxel_gain_chord_ms / utility_ms,
        voxel_gain_chord_over_trilinear: chord_gain.value / gain.value,
        grid_bytes,
        render_ms,
        render_by_rays_ms,
        utility_rays_marched: pruned.rays_marched,
        utility_samples: pruned.samples,
        scan_s,
        scan_peak_rss_mb,
        threads: rayon::current_num_threads(),
    };
    println!("{}", serde_json::to_string(&report)?);
    if let Some(path) = &args.readme {
        crate::report::rewrite_readme_block(path, "bench", &report.markdown(args.repeat))?;
    }
    Ok(())
}

/// Whether this CPU has AVX2, the width fusion's and the voxel gain's loops are compiled for
/// (the same check as the utility marcher's AVX2 backend).
fn has_avx2() -> bool {
    Backend::Avx2.is_available()
}

/// The widest SIMD this CPU offers the kernels: the utility's marcher uses AVX-512 or AVX2,
/// fusion's and the voxel gain's loops AVX2.
fn simd_width() -> &'static str {
    if Backend::Avx512.is_available() {
        "AVX-512"
    } else if has_avx2() {
        "AVX2 (no AVX-512)"
    } else {
        "no AVX2"
    }
}

impl BenchReport {
    /// The figures as the README's performance table, naming the CPU, its SIMD width and the
    /// host-load indicator.
    fn markdown(&self, repeat: usize) -> String {
        let fusion_loops = if has_avx2() { "AVX2 loops" } else { "baseline loops" };
        let marcher = format!("{} marcher", self.utility_backend);
        // The voxel gain marches its rays' transmittance by the same backend, then sums each
        // ray's visits in the loops compiled for AVX2.
        let gain_path = format!("{} transmittance, {fusion_loops}", self.utility_backend);
        let rows: Vec<(String, String, String)> = vec![
            (
                "fuse a 960 × 540 frame into the 150 × 150 × 350 grid (synthetic bench frame)".into(),
                ms(self.fuse_ms),
                fusion_loops.into(),
            ),
            (
                "fuse a trial's frames (a GradientNBV trial on stage6, in order), per view".into(),
                ms(self.fuse_trial_view_ms),
                fusion_loops.into(),
            ),
            (
                "ray sum I_s + exact gradient, 960 × 540 rays × 128 samples, pruned".into(),
                ms(self.utility_ms),
                marcher.clone(),
            ),
            ("I_s value only".into(), ms(self.utility_value_ms), marcher),
            (
                "I_s + gradient, one ray at a time (reference marcher)".into(),
                ms(self.utility_scalar_ms),
                "scalar".into(),
            ),
            ("I_s dense (unpruned) reference".into(), ms(self.utility_dense_ms), "scalar".into()),
            ("voxel gain G + exact gradient, same view".into(), ms(self.voxel_gain_ms), gain_path.clone()),
            ("G value only".into(), ms(self.voxel_gain_value_ms), gain_path.clone()),
            (
                "G with chord visits (`voxel_gain_chord`) + exact gradient".into(),
                ms(self.voxel_gain_chord_ms),
                gain_path.clone(),
            ),
            ("G with chord visits, value only".into(), ms(self.voxel_gain_chord_value_ms), gain_path),
            ("render a 960 × 540 RGB-D frame (stage4, depth buffer)".into(), ms(self.render_ms), "–".into()),
            (
                "the same frame by casting every pixel's ray (`render_by_rays_ms`)".into(),
                ms(self.render_by_rays_ms),
                "–".into(),
            ),
        ];
        let mut text = format!(
            "{}, {}, {} threads, median of {repeat} runs; `render_by_rays_ms` {:.0} is the host-load indicator\n\n",
            cpu_model(),
            simd_width(),
            self.threads,
            self.render_by_rays_ms
        );
        text.push_str("| what | ms | code path |\n|---|---:|---|\n");
        for (what, value, path) in rows {
            text.push_str(&format!("| {what} | {value} | {path} |\n"));
        }
        text.push_str(&format!(
            "\nThe default `nbv scan` (stage6, 32 views, ScreenedNBV, recording off) takes {:.1} s on one core, peak RSS {}.\n",
            self.scan_s,
            self.scan_peak_rss_mb.map_or("not measured".to_string(), |mb| format!("{mb:.0} MB"))
        ));
        text.push_str(&format!(
            "\nG + gradient costs {:.1}× I_s + gradient on the same view, with chord visits {:.1}× (its G {:.3}× the \
             trilinear G's). Pruned against dense: I_s within {:.1e} \
             (gradient cosine {:.11}), G within {:.1e}. The grid with its fusion buffers holds {:.1} MB after a frame.\n",
            self.voxel_gain_cost_ratio,
            self.voxel_gain_chord_cost_ratio,
            self.voxel_gain_chord_over_trilinear,
            self.utility_rel_err,
            self.gradient_cosine,
            self.voxel_gain_rel_err,
            self.grid_bytes as f64 / 1e6
        ));
        text
    }
}

/// A time in the table: three significant figures, at least one decimal below 100 ms.
fn ms(x: f64) -> String {
    if x >= 100.0 {
        format!("{x:.0}")
    } else {
        format!("{x:.1}")
    }
}

/// Median time to render the default trial's view 0 by casting every pixel's ray through the
/// BVH (at most 3 runs): the host-load indicator reported beside every timing, ms.
fn render_by_rays_ms(truth: &nbv_sim::scene::SceneTruth, camera: &CameraIntrinsics, repeat: usize) -> f64 {
    median_ms(repeat.min(3), || {
        nbv_sim::sensor::render_frame_by_rays(
            &truth.raycaster,
            camera,
            &truth.start_view.pose(),
            &Default::default(),
            1,
        );
    })
}

/// The trial `--trials` profiles first: GradientNBV on stage6's middle node, seed 0.
fn profiled_trial(registry: &PlannerRegistry, planner: &str) -> nbv_sim::config::TrialConfig {
    let mut config = nbv_sim::config::TrialConfig::default_plant();
    if let nbv_sim::config::SceneSpec::Plant { preset, .. } = &mut config.scene {
        *preset = nbv_sim::plant::PresetName::Stage6;
    }
    config.planner = registry.default_spec(planner);
    config
}

/// Mean time per view to fuse a real trial's frames: the views a GradientNBV trial took, each
/// rendered with the trial's depth noise and fused in order into a fresh grid of the trial's
/// geometry (median over `repeat` passes), ms. These frames, at the arm's distance from the
/// leaves, cost fusion more than the synthetic frame of `fuse_ms`.
fn fuse_trial_view_ms(registry: &PlannerRegistry, repeat: usize) -> Result<f64> {
    use crate::trial::{self, RecordTarget, RunOptions};
    let path = registry.reference(nbv_sim::registry::Reference::Path).context("no planner is the path reference")?;
    let config = profiled_trial(registry, path.name);
    let options =
        RunOptions { record: RecordTarget::None, log_images: false, with_logging: false, single_threaded: false };
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let result = trial::prepare_with(registry, config.clone(), &options, stop)?.run()?;
    let truth = nbv_sim::scene::SceneTruth::build(&config)?;
    let frames: Vec<_> = result
        .views
        .iter()
        .map(|v| {
            let pose = Viewpoint::new(Vector3::from(v.camera_m), Vector3::from(v.target_m)).pose();
            let frame = nbv_sim::sensor::render_frame(&truth.raycaster, &config.camera, &pose, &config.depth_noise, 1);
            (pose, frame)
        })
        .collect();
    let mut result = Ok(());
    let ms = median_ms(repeat, || {
        let mut grid = VoxelGrid::new(truth.grid, truth.roi, config.fusion).expect("the trial's grid is valid");
        for (pose, frame) in &frames {
            if let Err(e) = fuse_depth(&mut grid, &config.camera, pose, &frame.depth, None) {
                result = Err(e);
            }
        }
    });
    result?;
    Ok(ms / frames.len().max(1) as f64)
}

/// The CPU's model name, as the kernel reports it.
fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find_map(|l| l.strip_prefix("model name").map(|v| v.trim_start_matches([' ', '\t', ':']).to_string()))
        })
        .unwrap_or_else(|| "unknown CPU".into())
}

/// `nbv bench --trials`: the per-stage profiles of a GradientNBV, a SamplingNBV and a ScreenedNBV
/// (the default planner's) trial.
fn profile_trials(registry: &PlannerRegistry, args: &BenchArgs) -> Result<()> {
    use crate::trial::{self, RecordTarget, RunOptions};
    let truth = nbv_sim::scene::SceneTruth::build(&nbv_sim::config::TrialConfig::default_plant())?;
    let render_by_rays_ms = render_by_rays_ms(&truth, &CameraIntrinsics::realsense_l515(), args.repeat);
    let mut text = format!(
        "{} ({} SIMD marcher), render_by_rays_ms {render_by_rays_ms:.0}\n\n",
        cpu_model(),
        Backend::detect().name()
    );
    let options =
        RunOptions { record: RecordTarget::None, log_images: false, with_logging: false, single_threaded: true };
    // The paper's two references and the commands' default, as the registry names them.
    use nbv_sim::registry::Reference;
    let profiled: Vec<&str> = [Reference::Path, Reference::Coverage, Reference::CommandDefault]
        .into_iter()
        .filter_map(|role| registry.reference(role).map(|p| p.name))
        .collect();
    for planner in profiled {
        let config = profiled_trial(registry, planner);
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (result, set_up, profile) = trial::run_profiled(registry, config, &options, stop)?;
        text.push_str(&format!(
            "{} on {}:\n{}\n",
            registry.display_name(planner),
            result.trial.scene.short_name(),
            crate::report::table::stage_profile_table(set_up, &profile, result.views.len())
        ));
    }
    print!("{text}");
    if let Some(path) = &args.readme {
        crate::report::rewrite_readme_block(path, "stage-profile", &format!("```text\n{text}```\n"))?;
    }
    Ok(())
}
