//! `nbv scenes`: how hard an experiment's scenes are before any planning: per scene group, the
//! mean ROI coverage at view 0 and how many trials start with the target undetected (the
//! denominator of occluded-node recall). This is what the scenes are calibrated against
//! (paper, node experiment: 45 % and 165 of 288; occlusion experiment: 7–13 %).

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use rayon::prelude::*;

use nbv_sim::config::RobotConfig;

use crate::experiments::{trial_config, trial_count, ExperimentKind, Scenes};
use crate::options::SceneArgs;
use crate::planners::PlannerRegistryExt;
use crate::trial::{self, RecordTarget, RunOptions};

/// Options of `nbv scenes`.
#[derive(Args, Debug, Clone)]
pub struct ScenesArgs {
    /// The experiment whose scenes are measured (all its trials, as `nbv experiment` runs them).
    #[arg(value_enum, default_value = "nodes")]
    pub which: ExperimentKind,
    /// Experiment seed (as for `nbv experiment`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Measure the `--quick` subset instead of the full experiment.
    #[arg(long)]
    pub quick: bool,
    /// Also write what the camera sees at view 0 as PNG images (`<scene>-trial<N>.png`) here.
    #[arg(long, value_name = "DIR")]
    pub images: Option<std::path::PathBuf>,
    /// Also write one PNG of every scene group at view 0 here (the first trial of each plant
    /// or occluder side, what the camera sees, a quarter of its size, named): the scene gallery.
    #[arg(long, value_name = "PATH")]
    pub gallery: Option<std::path::PathBuf>,
    #[command(flatten)]
    pub scenes: SceneArgs,
}

/// View 0 of one trial.
struct StartView {
    group: String,
    coverage_pct: f64,
    undetected: bool,
    visible_fraction: f64,
}

/// Runs view 0 of every trial and prints one Markdown line per scene group and a total.
/// View 0 is the same for every planner, so the app's own scripted planner takes it.
pub fn run(args: ScenesArgs) -> Result<()> {
    let scenes = args.scenes.scenes()?;
    let n = trial_count(args.which, args.quick, &scenes.plants);
    if let Some(dir) = &args.images {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let bar = ProgressBar::new(n as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} start views · ETA {eta}")
            .expect("valid template"),
    );
    let views: Vec<StartView> = (0..n)
        .into_par_iter()
        .map(|t| {
            if let Some(dir) = &args.images {
                write_start_image(dir, args.which, t, args.seed, args.quick, &scenes)?;
            }
            let view = start_view(args.which, t, args.seed, args.quick, &scenes);
            bar.inc(1);
            view
        })
        .collect::<Result<_>>()?;
    bar.finish_and_clear();
    let mut groups: BTreeMap<String, Vec<&StartView>> = BTreeMap::new();
    for v in &views {
        groups.entry(v.group.clone()).or_default().push(v);
    }
    println!("| scenes | trials | ROI coverage at view 0 (%) | target undetected at view 0 | visible fraction of the target |");
    println!("|---|---|---|---|---|");
    let line = |name: &str, vs: &[&StartView]| {
        let k = vs.len() as f64;
        println!(
            "| {name} | {} | {:.1} | {} ({:.0} %) | {:.2} |",
            vs.len(),
            vs.iter().map(|v| v.coverage_pct).sum::<f64>() / k,
            vs.iter().filter(|v| v.undetected).count(),
            100.0 * vs.iter().filter(|v| v.undetected).count() as f64 / k,
            vs.iter().map(|v| v.visible_fraction).sum::<f64>() / k,
        );
    };
    for (name, vs) in &groups {
        line(name, vs);
    }
    let all: Vec<&StartView> = views.iter().collect();
    line("**all**", &all);
    if let Some(path) = &args.gallery {
        write_gallery(path, args.which, n, args.seed, args.quick, &scenes)?;
        println!("wrote the scene gallery to {}", path.display());
    }
    Ok(())
}

/// The gallery's tiles per row.
const GALLERY_COLUMNS: usize = 4;
/// The gallery's images are the camera's, binned by this factor.
const GALLERY_BINNING: u32 = 4;
/// Height of each tile's caption strip, pixels.
const GALLERY_CAPTION_PX: u32 = 24;

/// Writes one PNG of the first trial of each scene group at view 0, in trial order, each
/// captioned with its group and trial.
fn write_gallery(
    path: &std::path::Path,
    kind: ExperimentKind,
    n: usize,
    seed: u64,
    quick: bool,
    scenes: &Scenes,
) -> Result<()> {
    use plotters::prelude::*;
    let mut firsts: Vec<(String, usize)> = Vec::new();
    for t in 0..n {
        let group = trial_config(kind, t, seed, quick, scenes).scene.short_name();
        if !firsts.iter().any(|(g, _)| *g == group) {
            firsts.push((group, t));
        }
    }
    let tiles: Vec<(String, usize, nbv_core::camera::CameraIntrinsics, Vec<[u8; 3]>)> = firsts
        .into_par_iter()
        .map(|(group, t)| {
            let config = trial_config(kind, t, seed, quick, scenes);
            let truth = nbv_sim::scene::SceneTruth::build(&config)?;
            let camera = config.camera.downscaled(GALLERY_BINNING);
            let frame = nbv_sim::sensor::render_frame(
                &truth.raycaster,
                &camera,
                &truth.start_view.pose(),
                &nbv_sim::sensor::DepthNoise::NONE,
                0,
            );
            Ok((group, t, camera, frame.color))
        })
        .collect::<Result<_>>()?;
    let Some((_, _, camera, _)) = tiles.first() else { anyhow::bail!("no scenes to draw") };
    let (tw, th) = (camera.width, camera.height);
    let cols = GALLERY_COLUMNS.min(tiles.len()) as u32;
    let rows = tiles.len().div_ceil(GALLERY_COLUMNS) as u32;
    let (w, h) = (cols * tw, rows * (th + GALLERY_CAPTION_PX));
    let mut pixels = vec![255u8; (w * h * 3) as usize];
    for (i, (_, _, _, color)) in tiles.iter().enumerate() {
        let (x0, y0) = ((i as u32 % cols) * tw, (i as u32 / cols) * (th + GALLERY_CAPTION_PX) + GALLERY_CAPTION_PX);
        for y in 0..th {
            for x in 0..tw {
                let at = (((y0 + y) * w + x0 + x) * 3) as usize;
                pixels[at..at + 3].copy_from_slice(&color[(y * tw + x) as usize]);
            }
        }
    }
    crate::report::figures::register_font();
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        let style = TextStyle::from((crate::report::figures::FONT, 15).into_font()).color(&BLACK);
        for (i, (group, t, _, _)) in tiles.iter().enumerate() {
            let (x0, y0) = ((i as u32 % cols) * tw, (i as u32 / cols) * (th + GALLERY_CAPTION_PX));
            root.draw(&Text::new(format!("{group} (trial {t})"), (x0 as i32 + 6, y0 as i32 + 4), style.clone()))
                .map_err(|e| anyhow::anyhow!("drawing failed: {e}"))?;
        }
        root.present().map_err(|e| anyhow::anyhow!("drawing failed: {e}"))?;
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let file = std::fs::File::create(path).with_context(|| format!("cannot write {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w, h);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()
        .and_then(|mut writer| writer.write_image_data(&pixels))
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// View 0 of trial `t`: it does not depend on the planner or on what carries the camera, so the
/// trial runs one view of the registry's smallest planner ([`Reference::Minimal`]) on the free
/// camera and keeps its first record.
///
/// [`Reference::Minimal`]: nbv_sim::registry::Reference::Minimal
fn start_view(kind: ExperimentKind, t: usize, seed: u64, quick: bool, scenes: &Scenes) -> Result<StartView> {
    let mut config = trial_config(kind, t, seed, quick, scenes);
    config.views = 1;
    config.robot = RobotConfig::free_camera();
    let registry = crate::planners::builtin();
    let minimal = registry.reference(nbv_sim::registry::Reference::Minimal).context("no minimal planner registered")?;
    config.planner = registry.default_spec(minimal.name);
    let group = config.scene.short_name();
    let options =
        RunOptions { record: RecordTarget::None, log_images: false, with_logging: false, single_threaded: true };
    let result = trial::prepare(config, &options, Arc::new(AtomicBool::new(false)))?.run()?;
    let v0 = result.views.first().with_context(|| format!("trial {t} recorded no view"))?;
    Ok(StartView {
        group,
        coverage_pct: v0.roi_coverage,
        undetected: !v0.target_detected,
        visible_fraction: v0.target_visible_fraction,
    })
}

/// Writes the colour image of trial `t`'s view 0 (rendered without noise) to `dir`.
fn write_start_image(
    dir: &std::path::Path,
    kind: ExperimentKind,
    t: usize,
    seed: u64,
    quick: bool,
    scenes: &Scenes,
) -> Result<()> {
    let config = trial_config(kind, t, seed, quick, scenes);
    let truth = nbv_sim::scene::SceneTruth::build(&config)?;
    let frame = nbv_sim::sensor::render_frame(
        &truth.raycaster,
        &config.camera,
        &truth.start_view.pose(),
        &nbv_sim::sensor::DepthNoise::NONE,
        0,
    );
    let path = dir.join(format!("{}-trial{t}.png", config.scene.short_name()));
    let file = std::fs::File::create(&path).with_context(|| format!("cannot write {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), config.camera.width, config.camera.height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let rgb: Vec<u8> = frame.color.iter().flatten().copied().collect();
    enc.write_header()
        .and_then(|mut w| w.write_image_data(&rgb))
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}
