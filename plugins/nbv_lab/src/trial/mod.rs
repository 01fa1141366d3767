//! Building and running one trial as a headless Bevy app.

pub mod scan;
pub mod session;

use std::net::{TcpStream, ToSocketAddrs};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use bevy::prelude::*;

use nbv_rerun::RerunRecorderPlugin;
use nbv_robot::ArmPlugin;
use nbv_sim::config::TrialConfig;
use nbv_sim::registry::{PlannerChoice, PlannerRegistry};
use nbv_sim::{NbvSimPlugins, StopSignal, TrialResult};

/// One trial's simulation as a plugin group: the sim, the arm when it carries the camera, the
/// configured planner and, when recording, the Rerun recorder.
pub struct TrialPlugins {
    /// Scene, sensor, detector, perception, motion and evaluation.
    pub sim: NbvSimPlugins,
    /// The arm carrying the camera (`None`: the free camera).
    pub arm: Option<ArmPlugin>,
    /// The planner and its parameters.
    pub planner: PlannerChoice,
    /// The recorder, when the run is recorded.
    pub recorder: Option<RerunRecorderPlugin>,
}

impl PluginGroup for TrialPlugins {
    fn build(self) -> bevy::app::PluginGroupBuilder {
        let mut group = bevy::app::PluginGroupBuilder::start::<Self>().add_group(self.sim);
        // The camera's carrier: the arm, or the free camera.
        group = match self.arm {
            Some(arm) => group.add(arm),
            None => group.add(nbv_sim::FreeCameraPlugin),
        };
        group = self.planner.add_to(group);
        if let Some(recorder) = self.recorder {
            group = group.add(recorder);
        }
        group
    }
}

/// Reads the configuration's planner through `planners` and writes its spec back in full, so
/// the result records every parameter the trial ran with.
pub fn resolve_planner(planners: &PlannerRegistry, config: &mut TrialConfig) -> crate::Result<PlannerChoice> {
    let planner = planners
        .resolve(&config.planner)
        .map_err(nbv_sim::SimError::from)
        .context("the trial configuration is not valid")?;
    config.planner = planner.spec();
    Ok(planner)
}

/// Where the recording goes.
#[derive(Clone, Debug, PartialEq)]
pub enum RecordTarget {
    /// Write an `.rrd` file.
    File(PathBuf),
    /// Stream to a running viewer at this gRPC URL.
    Connect(String),
    /// Do not record.
    None,
}

/// Opens the Rerun stream; fails (creating nothing else) if the file cannot be written.
pub(crate) fn open_recording(target: &RecordTarget, name: &str) -> Result<Option<rerun::RecordingStream>> {
    let builder = rerun::RecordingStreamBuilder::new("gradient_nbv").recording_name(name);
    match target {
        RecordTarget::None => Ok(None),
        RecordTarget::File(path) => {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                if !dir.exists() {
                    std::fs::create_dir_all(dir)
                        .with_context(|| format!("cannot create the recording directory {}", dir.display()))?;
                }
            }
            if path.is_dir() {
                return Err(crate::error::invalid_input(format!(
                    "cannot write the recording to {}: it is a directory",
                    path.display()
                )));
            }
            let stream =
                builder.save(path).with_context(|| format!("cannot write the recording to {}", path.display()))?;
            Ok(Some(stream))
        }
        RecordTarget::Connect(addr) => {
            let url = viewer_url(addr);
            probe_viewer(&url)?;
            let stream = builder
                .connect_grpc_opts(url.clone())
                .with_context(|| format!("cannot connect to a Rerun viewer at {url}"))?;
            Ok(Some(stream))
        }
    }
}

/// How long `--connect` waits for a viewer to accept a connection before the run is refused.
pub const VIEWER_PROBE_TIMEOUT: Duration = Duration::from_secs(3);

/// How long the end of a run waits for a streamed recording to reach a viewer that still
/// accepts connections.
const VIEWER_FLUSH_TIMEOUT: Duration = Duration::from_secs(20);

/// The gRPC URL of the viewer at `--connect ADDR` (a bare `host:port` is the viewer's proxy).
fn viewer_url(addr: &str) -> String {
    if addr.contains("://") {
        addr.to_owned()
    } else {
        format!("rerun+http://{addr}/proxy")
    }
}

/// Fails unless something accepts a TCP connection at the viewer URL's host and port.
///
/// The Rerun SDK connects lazily and retries for ever, so without this a wrong address would run
/// the whole trial before anything noticed; a refused or silent port now ends the run before it
/// starts, within [`VIEWER_PROBE_TIMEOUT`] per resolved address.
fn probe_viewer(url: &str) -> Result<()> {
    let host_port = viewer_host_port(url);
    let addrs: Vec<_> = host_port
        .to_socket_addrs()
        .with_context(|| format!("cannot resolve the Rerun viewer address {host_port} (from {url})"))?
        .collect();
    let mut last_error = None;
    for addr in addrs.iter().take(2) {
        match TcpStream::connect_timeout(addr, VIEWER_PROBE_TIMEOUT) {
            Ok(_) => return Ok(()),
            Err(e) => last_error = Some(e),
        }
    }
    match last_error {
        Some(e) => Err(crate::error::not_reached(format!(
            "no Rerun viewer answers at {url} ({e}); start one with `rerun`, or record to a file"
        ))),
        None => Err(crate::error::not_reached(format!("the Rerun viewer address {host_port} resolves to nothing"))),
    }
}

/// The `host:port` a viewer URL names (Rerun's gRPC port, 9876, when it names none).
fn viewer_host_port(url: &str) -> String {
    let authority = url.split_once("://").map_or(url, |(_, rest)| rest);
    let authority = authority.split('/').next().unwrap_or(authority);
    if authority.rsplit_once(':').is_some_and(|(_, p)| p.parse::<u16>().is_ok()) {
        authority.to_owned()
    } else {
        format!("{authority}:9876")
    }
}

/// A ready-to-run trial.
pub struct PreparedTrial {
    app: App,
    recording: Option<rerun::RecordingStream>,
    /// The URL of the viewer the recording streams to (whose loss is a warning), `None` when it
    /// goes to a file.
    viewer: Option<String>,
}

/// Options of one run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Recording destination.
    pub record: RecordTarget,
    /// Log images and the voxel map (large) besides poses and metrics.
    pub log_images: bool,
    /// Install Bevy's log plugin (once per process).
    pub with_logging: bool,
    /// Run every system on the calling thread instead of Bevy's task pool. Batch sweeps use it
    /// with a one-thread rayon pool per trial: trials in parallel, each on one core, keep every
    /// core busy without hand-offs between threads (results are the same either way).
    pub single_threaded: bool,
}

/// Validates the configuration, builds the scene and the app, and opens the recording: every
/// error that bad input can cause happens here, before anything is written. The planner is
/// one of the app's own ([`crate::planners::builtin`]).
pub fn prepare(config: TrialConfig, options: &RunOptions, stop: Arc<AtomicBool>) -> crate::Result<PreparedTrial> {
    prepare_with(&crate::planners::builtin(), config, options, stop)
}

/// [`prepare`] with the planners of `planners`, e.g. the app's plus one of another crate.
pub fn prepare_with(
    planners: &PlannerRegistry,
    mut config: TrialConfig,
    options: &RunOptions,
    stop: Arc<AtomicBool>,
) -> crate::Result<PreparedTrial> {
    let planner = resolve_planner(planners, &mut config)?;
    let sim = NbvSimPlugins::new(config).context("the trial configuration is not valid")?;
    let cfg = sim.config().clone();
    let arm = if cfg.robot.enabled {
        Some(ArmPlugin::new(&cfg.robot, sim.scene()).context("cannot set up the arm")?)
    } else {
        None
    };
    let name = format!("{}-{}-seed{}", cfg.scene.short_name(), cfg.planner.name, cfg.seed);
    let recording = open_recording(&options.record, &name)?;
    let mut app = App::new();
    app.add_plugins(MinimalPlugins);
    if options.with_logging {
        // The gRPC client's own retry errors are reported once, as the run's warning.
        let filter = format!("{},re_grpc_client=off", bevy::log::DEFAULT_FILTER);
        app.add_plugins(bevy::log::LogPlugin { filter, ..Default::default() });
    }
    app.add_plugins(TrialPlugins {
        sim,
        arm,
        planner,
        recorder: recording
            .as_ref()
            .map(|stream| RerunRecorderPlugin { stream: stream.clone(), log_images: options.log_images }),
    });
    app.insert_resource(StopSignal(stop));
    if options.single_threaded {
        let mut schedules = app.world_mut().resource_mut::<Schedules>();
        for (_, schedule) in schedules.iter_mut() {
            schedule.set_executor(bevy::ecs::schedule::SingleThreadedExecutor::new());
        }
    }
    let viewer = match &options.record {
        RecordTarget::Connect(addr) => Some(viewer_url(addr)),
        _ => None,
    };
    Ok(PreparedTrial { app, recording, viewer })
}

impl PreparedTrial {
    /// Adds plugins beside the trial's own (an instrument such as `nbv diagnose`'s).
    pub fn add_plugins<M>(&mut self, plugins: impl bevy::app::Plugins<M>) {
        self.app.add_plugins(plugins);
    }

    /// Inserts a resource into the trial's world, replacing the plugins' own (a stage's setting
    /// chosen by the caller, such as [`nbv_sim::ViewScoring`]).
    pub fn insert_resource<R: Resource>(&mut self, resource: R) {
        self.app.world_mut().insert_resource(resource);
    }

    /// Inserts a non-send resource into the trial's world (a planner's driver, such as the
    /// external planner's).
    pub fn insert_non_send<R: 'static>(&mut self, resource: R) {
        self.app.world_mut().insert_non_send(resource);
    }

    /// Runs the trial to its last view (or until stopped) and flushes the recording.
    pub fn run(self) -> crate::Result<TrialResult> {
        self.run_then(|_| ()).map(|(result, ())| result)
    }

    /// Runs the trial like [`run`](Self::run), then hands its world to `take` (to read what an
    /// added plugin collected).
    pub fn run_then<T>(mut self, take: impl FnOnce(&mut World) -> T) -> crate::Result<(TrialResult, T)> {
        let (exit, result) = nbv_sim::run_trial(&mut self.app);
        let taken = take(self.app.world_mut());
        let mut result = result.context("the trial ended without a result");
        if let Some(rec) = self.recording.take() {
            let Some(url) = &self.viewer else {
                rec.flush_blocking().context("flushing the recording")?;
                return finish(exit, result, taken).map_err(Into::into);
            };
            // A viewer that was closed mid-run refuses the connection at once; waiting for its
            // stream to drain would only keep the results from the user for the whole timeout.
            let wait = if probe_viewer(url).is_ok() { VIEWER_FLUSH_TIMEOUT } else { Duration::ZERO };
            if let Err(e) = rec.flush_with_timeout(wait) {
                // A viewer that went away mid-run loses only its stream: the run's results stand.
                if let Ok(r) = &mut result {
                    r.warnings.push(nbv_sim::WarningRecord::new(
                        nbv_sim::WarningKind::Recording,
                        format!("the viewer stopped answering, its recording is incomplete: {e}"),
                    ));
                }
                // The SDK's sink thread can stay blocked on a full channel to a viewer that never
                // comes back, and dropping the last stream handle joins that thread: it would hang
                // for ever. The stream and the app holding its clones are leaked instead (the
                // threads end with the process).
                std::mem::forget(rec);
                std::mem::forget(self);
                return finish(exit, result, taken).map_err(Into::into);
            }
        }
        finish(exit, result, taken).map_err(Into::into)
    }
}

/// Runs a trial on one core, as the experiment sweeps run each trial (the single-threaded
/// executor and a one-thread rayon pool), with [`StageProfilePlugin`] timing its stages.
/// Returns the result, the time `prepare` took, and the profile. The planner is one of
/// `planners`.
///
/// [`StageProfilePlugin`]: nbv_sim::profile::StageProfilePlugin
pub fn run_profiled(
    planners: &PlannerRegistry,
    config: TrialConfig,
    options: &RunOptions,
    stop: Arc<AtomicBool>,
) -> crate::Result<(TrialResult, Duration, nbv_sim::profile::StageProfile)> {
    let options = RunOptions { single_threaded: true, ..options.clone() };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().context("cannot start the trial's thread")?;
    pool.install(|| -> crate::Result<_> {
        let started = std::time::Instant::now();
        let mut prepared = prepare_with(planners, config, &options, stop)?;
        let set_up = started.elapsed();
        prepared.add_plugins(nbv_sim::profile::StageProfilePlugin);
        let (result, profile) = prepared.run_then(|world| world.remove_resource::<nbv_sim::profile::StageProfile>())?;
        Ok((result, set_up, profile.context("the profile was not kept")?))
    })
}

/// The outcome of a run whose recording is dealt with.
fn finish<T>(exit: AppExit, result: Result<TrialResult>, taken: T) -> Result<(TrialResult, T)> {
    if let AppExit::Error(code) = exit {
        bail!("the simulation exited with error code {code}");
    }
    Ok((result?, taken))
}

/// Installs the Ctrl-C handler: the first press sets the returned flag (the caller finishes its
/// current step and stops cleanly, printing `message`), a second one exits at once.
pub fn stop_on_ctrl_c(message: &'static str) -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    let _ = ctrlc::set_handler(move || {
        if flag.swap(true, std::sync::atomic::Ordering::Relaxed) {
            std::process::exit(130);
        }
        eprintln!("{message}");
    });
    stop
}

/// The default recording path `recordings/<scene>-<planner>-seed<N>.rrd`.
pub fn default_record_path(config: &TrialConfig) -> PathBuf {
    Path::new("recordings").join(format!(
        "{}-{}-seed{}.rrd",
        config.scene.short_name(),
        config.planner.name,
        config.seed
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_connect_address_becomes_the_viewers_url_and_port() {
        assert_eq!(viewer_url("127.0.0.1:9877"), "rerun+http://127.0.0.1:9877/proxy");
        assert_eq!(viewer_url("rerun+http://host:1234/proxy"), "rerun+http://host:1234/proxy");
        assert_eq!(viewer_host_port("rerun+http://127.0.0.1:9877/proxy"), "127.0.0.1:9877");
        assert_eq!(viewer_host_port("rerun+http://viewer.local/proxy"), "viewer.local:9876");
        assert_eq!(viewer_host_port("[::1]:9000"), "[::1]:9000");
    }

    #[test]
    fn the_probe_accepts_a_listening_port_and_refuses_a_closed_one() {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let open = listener.local_addr().unwrap();
        assert!(probe_viewer(&viewer_url(&open.to_string())).is_ok());
        // A port that was just free: bound, then released.
        let closed = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap();
        let e = probe_viewer(&viewer_url(&closed.to_string())).unwrap_err().to_string();
        assert!(e.starts_with("no Rerun viewer answers at rerun+http://127.0.0.1:"), "{e}");
    }
}
