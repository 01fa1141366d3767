//! A trial driven view by view from outside the app: the Python package's stepwise trial and
//! its planners in the experiments.
//!
//! A [`Session`] runs the same app as `nbv run` ([`crate::trial::prepare_with`]) on a thread
//! of its own, with the external planner ([`planner_external`]) in the planner's seat. At each
//! planned view the planner's system hands the session a [`Snapshot`] and waits; meanwhile the
//! session's owner may evaluate the utility on that view's map ([`Session::utility`]) and ask
//! whether the carrier can take a viewpoint ([`Session::reachable`]), both counted as a
//! built-in planner's are, and then answers with the next viewpoint ([`Session::propose`]).
//! The app's thread and the owner's take turns: exactly one of them works at any time, so a
//! session's trial computes the same bits as the same trial run by `nbv run`.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, Receiver, Sender};
use std::sync::Arc;
use std::thread::JoinHandle;

use anyhow::{anyhow, bail, Context, Result};

use nbv_core::camera::Viewpoint;
use nbv_core::tracker::Track;
use nbv_core::utility::Utility;
use nbv_core::CoreError;
use nbv_sim::config::{PlannerSpec, TrialConfig};
use nbv_sim::planner::{MotionFailure, ViewConstraints};
use nbv_sim::registry::PlannerRegistry;
use nbv_sim::{TrialResult, ViewRecord};
use planner_external::{
    Driver, ExternalDriver, ExternalParams, PlanningView, Proposal, RoiMap, UtilityQuery, ViewImages,
};

use crate::trial::{RecordTarget, RunOptions};

/// The app's planners and the external one: what a session's trials resolve their planner with.
pub fn registry() -> PlannerRegistry {
    crate::planners::builtin().with::<planner_external::ExternalPlanner>()
}

/// A planned view as the session's owner sees it.
#[derive(Clone, Debug)]
pub struct Snapshot {
    /// The view index k (0: the predefined start view).
    pub index: usize,
    /// The view just taken, ξ_k.
    pub viewpoint: Viewpoint,
    /// The metrics of views 0 ..= k.
    pub records: Vec<ViewRecord>,
    /// The node tracker's tracks.
    pub tracks: Vec<Track>,
    /// The id of the track the planners take for the target, when there is one.
    pub target_track: Option<u32>,
    /// V^C and the ROI.
    pub constraints: ViewConstraints,
    /// The map around the ROI.
    pub map: RoiMap,
    /// The view's images, when the session asks for them ([`SessionOptions::images`]).
    pub images: Option<ViewImages>,
    /// Utility calls so far.
    pub utility_calls: u64,
    /// Refused proposals so far.
    pub motion_failures: u32,
}

/// Where a session stands after a step.
#[derive(Clone, Debug)]
pub enum Step {
    /// View k is taken and the next one is to be planned.
    Planning(Box<Snapshot>),
    /// The trial is over (its last view taken, or stopped).
    Finished(Box<TrialResult>),
}

/// What the session's owner asks of the planner's system.
enum Command {
    Utility(UtilityQuery),
    Reachable(Viewpoint),
    Propose(Proposal),
}

/// What the app's thread answers.
enum Event {
    Planning(Box<Snapshot>),
    Final(Box<Snapshot>),
    Utility(Result<Utility, CoreError>),
    Reachable(Result<(), MotionFailure>),
    Finished(Result<Box<TrialResult>>),
}

/// The external planner's driver in a session: it sends each planned view to the owner and
/// serves the owner's questions until the owner proposes.
struct ChannelDriver {
    commands: Receiver<Command>,
    events: Sender<Event>,
    map_margin: usize,
    images: bool,
}

impl ChannelDriver {
    fn snapshot(&self, view: &PlanningView<'_>) -> Snapshot {
        Snapshot {
            index: view.index(),
            viewpoint: view.viewpoint(),
            records: view.records().to_vec(),
            tracks: view.tracks().iter().map(|t| (*t).clone()).collect(),
            target_track: view.target_track().map(|t| t.id),
            constraints: *view.constraints(),
            map: view.roi_map(self.map_margin),
            images: if self.images { view.images() } else { None },
            utility_calls: view.utility_calls(),
            motion_failures: view.motion_failures(),
        }
    }
}

impl Driver for ChannelDriver {
    fn finish(&mut self, view: &mut PlanningView<'_>) {
        let _ = self.events.send(Event::Final(Box::new(self.snapshot(view))));
    }

    fn plan(&mut self, view: &mut PlanningView<'_>) -> Proposal {
        let snapshot = self.snapshot(view);
        if self.events.send(Event::Planning(Box::new(snapshot))).is_err() {
            return Proposal::Stop;
        }
        loop {
            // A session dropped mid-trial ends it.
            let Ok(command) = self.commands.recv() else { return Proposal::Stop };
            let answer = match command {
                Command::Utility(query) => Event::Utility(view.utility(&query)),
                Command::Reachable(v) => Event::Reachable(view.reachable(&v)),
                Command::Propose(p) => return p,
            };
            if self.events.send(answer).is_err() {
                return Proposal::Stop;
            }
        }
    }
}

/// How a session runs its trial.
#[derive(Clone, Debug)]
pub struct SessionOptions {
    /// The name the trial's planner carries in results ([`ExternalParams::label`]).
    pub label: String,
    /// The measure each view's recorded utility is scored in ([`ExternalParams::objective`]).
    pub objective: nbv_core::utility::GainMeasure,
    /// Voxels of margin around the ROI's box in each snapshot's map.
    pub map_margin: usize,
    /// Where the recording goes.
    pub record: RecordTarget,
    /// Log images and the voxel map besides poses and metrics.
    pub log_images: bool,
    /// Hand each snapshot the view's images (colour, depth, node masks).
    pub images: bool,
    /// Score each view's utility into its record ([`nbv_sim::ViewScoring`]); off, the records'
    /// `utility` is NaN and a view costs one utility evaluation less (nothing else reads it).
    pub score_views: bool,
}

impl Default for SessionOptions {
    fn default() -> Self {
        Self {
            label: ExternalParams::default().label,
            objective: Default::default(),
            map_margin: 0,
            record: RecordTarget::None,
            log_images: false,
            images: false,
            score_views: true,
        }
    }
}

/// A trial whose planner is the session's owner.
pub struct Session {
    commands: Sender<Command>,
    events: Receiver<Event>,
    worker: Option<JoinHandle<()>>,
    stop: Arc<AtomicBool>,
    /// The view waiting for a proposal, when one is.
    planning: bool,
    /// The trial's last view, once it is taken.
    last: Option<Box<Snapshot>>,
}

/// The session's trial answered with something other than what was asked: a bug, not input.
fn out_of_turn() -> crate::Error {
    anyhow!("the session's trial answered out of turn").into()
}

impl Session {
    /// Starts `config`'s trial with the external planner (its own planner is replaced), and
    /// runs it to its first planned view. Bad configuration fails here with the field's path
    /// (a [`nbv_sim::ConfigError`] in the error's chain).
    pub fn start(mut config: TrialConfig, options: &SessionOptions) -> crate::Result<(Session, Step)> {
        let params = ExternalParams { label: options.label.clone(), objective: options.objective };
        config.planner =
            PlannerSpec::with_params("external", serde_json::to_value(params).expect("parameters serialise"));
        let (command_tx, command_rx) = channel();
        let (event_tx, event_rx) = channel();
        let stop = Arc::new(AtomicBool::new(false));
        let run_options = RunOptions {
            record: options.record.clone(),
            log_images: options.log_images,
            with_logging: false,
            single_threaded: true,
        };
        let driver = ChannelDriver {
            commands: command_rx,
            events: event_tx.clone(),
            map_margin: options.map_margin,
            images: options.images,
        };
        let worker_stop = stop.clone();
        let score_views = options.score_views;
        let worker = std::thread::Builder::new()
            .name("nbv-session".into())
            .spawn(move || {
                // One core, as the experiments run each trial: the session's timings compare
                // with theirs.
                let result = rayon::ThreadPoolBuilder::new()
                    .num_threads(1)
                    .build()
                    .context("cannot start the trial's thread")
                    .and_then(|pool| {
                        pool.install(|| -> Result<TrialResult> {
                            let planners = registry();
                            let mut prepared =
                                crate::trial::prepare_with(&planners, config, &run_options, worker_stop)?;
                            prepared.insert_non_send(ExternalDriver(Box::new(driver)));
                            prepared.insert_resource(nbv_sim::ViewScoring(score_views));
                            Ok(prepared.run()?)
                        })
                    });
                let _ = event_tx.send(Event::Finished(result.map(Box::new)));
            })
            .context("cannot start the session's thread")?;
        let mut session =
            Session { commands: command_tx, events: event_rx, worker: Some(worker), stop, planning: false, last: None };
        let step = session.next_step()?;
        Ok((session, step))
    }

    /// Waits for the app's next hand-off.
    fn next_step(&mut self) -> Result<Step> {
        let mut event = self.events.recv();
        if let Ok(Event::Final(last)) = event {
            self.last = Some(last);
            event = self.events.recv();
        }
        match event {
            Ok(Event::Planning(snapshot)) => {
                self.planning = true;
                Ok(Step::Planning(snapshot))
            }
            Ok(Event::Finished(result)) => {
                self.planning = false;
                self.join();
                Ok(Step::Finished(result?))
            }
            Ok(_) => bail!("the session's trial answered out of turn"),
            Err(_) => {
                self.planning = false;
                self.join();
                bail!("the session's trial ended without a result")
            }
        }
    }

    fn join(&mut self) {
        if let Some(worker) = self.worker.take() {
            let _ = worker.join();
        }
    }

    /// The trial's last view (its final map, tracks and metrics), once the trial has taken it.
    pub fn last_view(&self) -> Option<&Snapshot> {
        self.last.as_deref()
    }

    /// True while a planned view waits for a proposal.
    pub fn is_planning(&self) -> bool {
        self.planning
    }

    fn ask(&mut self, command: Command) -> Result<Event> {
        if !self.planning {
            bail!("the trial is over: no view waits for a plan");
        }
        self.commands.send(command).map_err(|_| anyhow!("the session's trial has ended"))?;
        self.events.recv().map_err(|_| anyhow!("the session's trial has ended"))
    }

    /// Evaluates the utility on the current view's map (counted in `utility_calls`).
    pub fn utility(&mut self, query: UtilityQuery) -> crate::Result<Utility> {
        match self.ask(Command::Utility(query))? {
            Event::Utility(u) => Ok(u.map_err(anyhow::Error::new)?),
            _ => Err(out_of_turn()),
        }
    }

    /// Whether the carrier can take the camera to `viewpoint` now (a refusal is counted as a
    /// motion failure, and returned as the inner error).
    pub fn reachable(&mut self, viewpoint: Viewpoint) -> crate::Result<Result<(), MotionFailure>> {
        match self.ask(Command::Reachable(viewpoint))? {
            Event::Reachable(r) => Ok(r),
            _ => Err(out_of_turn()),
        }
    }

    /// Answers the planned view and runs the trial to its next one (or its end).
    pub fn propose(&mut self, proposal: Proposal) -> crate::Result<Step> {
        self.send_proposal(proposal)?;
        Ok(self.next_step()?)
    }

    /// Answers the planned view without waiting: the trial runs on its thread while the
    /// caller answers other sessions (a vector of worlds stepping in parallel);
    /// [`wait`](Self::wait) then takes the next step.
    pub fn send_proposal(&mut self, proposal: Proposal) -> crate::Result<()> {
        if !self.planning {
            return Err(anyhow!("the trial is over: no view waits for a plan").into());
        }
        self.planning = false;
        self.commands.send(Command::Propose(proposal)).map_err(|_| anyhow!("the session's trial has ended").into())
    }

    /// Waits for the step a [`send_proposal`](Self::send_proposal) started.
    pub fn wait(&mut self) -> crate::Result<Step> {
        Ok(self.next_step()?)
    }

    /// Ends the trial now, keeping the views taken so far (its result is marked incomplete).
    pub fn stop(&mut self) -> crate::Result<TrialResult> {
        self.stop.store(true, Ordering::Relaxed);
        loop {
            let step = if self.planning { self.propose(Proposal::Stop)? } else { self.next_step()? };
            if let Step::Finished(result) = step {
                return Ok(*result);
            }
        }
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        // The driver sees the closed channel, stops the trial and the thread ends.
        self.stop.store(true, Ordering::Relaxed);
        let (dead_tx, _) = channel();
        drop(std::mem::replace(&mut self.commands, dead_tx));
        self.join();
    }
}
