//! `gradient_nbv._native`: the Python package's native module. The package's Python layer
//! (`python/gradient_nbv`) wraps it in typed objects; this module hands configurations and
//! results across as Python objects (dicts and lists with the fields of the command line's JSON
//! files, in their order, serialised by serde through pythonize, so every float keeps its bits)
//! and the map and images as numpy arrays.
//!
//! Every call that works releases the GIL once it has read its Python arguments (a
//! configuration is read from its dict with the GIL held). A long call (a trial, an experiment) runs on a thread
//! of its own while the calling thread waits with the GIL released and checks Python's signals
//! every [`SIGNAL_POLL`]: Ctrl-C stops it as the command line's Ctrl-C does (an experiment lets
//! its running trials finish, keeping every result written) and raises `KeyboardInterrupt`.
//! No panic crosses into Python: PyO3 turns one into `PanicException`, and the long calls catch
//! theirs on their own thread.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{channel, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use numpy::{PyArray1, PyArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use nbv_core::camera::Viewpoint;
use nbv_core::utility::GainMeasure;
use nbv_lab::experiments::{BatchRun, ExperimentBatch, ExperimentKind, Scenes};
use nbv_lab::trial::session::{Session, SessionOptions, Snapshot, Step};
use nbv_lab::trial::{RecordTarget, RunOptions};
use nbv_sim::config::TrialConfig;
use nbv_sim::ConfigError;
use planner_external::{Proposal, UtilityQuery};

/// How often a waiting call checks Python's signals.
const SIGNAL_POLL: Duration = Duration::from_millis(50);

/// The Python exception for an error of the library: `ValueError` for bad input (a
/// configuration error names its field's path), `RuntimeError` for the rest.
fn to_py(e: impl Into<anyhow::Error>) -> PyErr {
    let e = nbv_lab::Error::from(e.into());
    if let Some(c) = e.find::<ConfigError>() {
        return PyValueError::new_err(c.to_string());
    }
    if let Some(nbv_sim::SimError::InvalidConfig(c)) = e.find::<nbv_sim::SimError>() {
        return PyValueError::new_err(c.to_string());
    }
    if let Some(c) = e.find::<nbv_core::CoreError>() {
        return PyValueError::new_err(c.to_string());
    }
    PyRuntimeError::new_err(e.to_string())
}

/// Reads a configuration from Python objects (a dict, as `default_config` gives it) with the
/// field's path in the error, then checks it the way a trial's start does (the planner's
/// parameters included).
fn config_from(config: &Bound<'_, PyAny>) -> PyResult<TrialConfig> {
    reject_non_finite(config, "config")?;
    let mut config: TrialConfig = serde_path_to_error::deserialize(&mut pythonize::Depythonizer::from_object(config))
        .map_err(|e| {
        let at = e.path().to_string();
        let at = if at == "." { "config".to_string() } else { at };
        PyValueError::new_err(format!("{at}: {}", e.inner()))
    })?;
    let planners = nbv_lab::trial::session::registry();
    let planner = planners.resolve(&config.planner).map_err(|e| PyValueError::new_err(e.to_string()))?;
    config.planner = planner.spec();
    config.validate().map_err(to_py)?;
    Ok(config)
}

/// Refuses NaN and infinity anywhere in a configuration, naming where: a configuration file
/// (JSON) cannot hold them, so neither can a configuration from Python.
fn reject_non_finite(value: &Bound<'_, PyAny>, at: &str) -> PyResult<()> {
    if let Ok(x) = value.cast::<pyo3::types::PyFloat>() {
        let x = x.value();
        if !x.is_finite() {
            return Err(PyValueError::new_err(format!(
                "{at}: {x} (NaN and infinity are not valid configuration values)"
            )));
        }
    } else if let Ok(map) = value.cast::<PyDict>() {
        for (key, item) in map.iter() {
            reject_non_finite(&item, &format!("{at}.{key}"))?;
        }
    } else if value.cast::<pyo3::types::PyList>().is_ok() || value.cast::<pyo3::types::PyTuple>().is_ok() {
        for (i, item) in value.try_iter()?.enumerate() {
            reject_non_finite(&item?, &format!("{at}[{i}]"))?;
        }
    }
    Ok(())
}

/// Runs `work` on a thread of its own while this one waits with the GIL released, checking
/// Python's signals: on Ctrl-C, `stop` is set and the work is waited for (it finishes what
/// it must keep), then `KeyboardInterrupt` is raised. A panic in `work` becomes `RuntimeError`.
fn interruptible<T: Send + 'static>(
    py: Python<'_>,
    stop: Arc<AtomicBool>,
    work: impl FnOnce() -> anyhow::Result<T> + Send + 'static,
) -> PyResult<T> {
    let (tx, rx) = channel();
    std::thread::Builder::new()
        .name("nbv-work".into())
        .spawn(move || {
            let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(work));
            let _ = tx.send(outcome);
        })
        .map_err(|e| PyRuntimeError::new_err(format!("cannot start a thread: {e}")))?;
    let mut interrupted: Option<PyErr> = None;
    // The receiver moves into each wait and back (it may not be shared while detached).
    let mut rx = rx;
    loop {
        let (received, back) = py.detach(move || (rx.recv_timeout(SIGNAL_POLL), rx));
        rx = back;
        match received {
            Ok(outcome) => {
                if let Some(e) = interrupted {
                    return Err(e);
                }
                return match outcome {
                    Ok(result) => result.map_err(to_py),
                    Err(panic) => {
                        let what = panic
                            .downcast_ref::<String>()
                            .cloned()
                            .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                            .unwrap_or_else(|| "unknown panic".into());
                        Err(PyRuntimeError::new_err(format!("internal error (a bug, please report it): {what}")))
                    }
                };
            }
            Err(RecvTimeoutError::Timeout) => {
                if let Err(e) = py.check_signals() {
                    if interrupted.is_some() {
                        // A second Ctrl-C: return now, leaving the work to end on its own.
                        return Err(e);
                    }
                    stop.store(true, Ordering::Relaxed);
                    interrupted = Some(e);
                }
            }
            Err(RecvTimeoutError::Disconnected) => {
                return Err(PyRuntimeError::new_err("the work's thread ended without an answer"));
            }
        }
    }
}

/// The embedded default trial's configuration, as a dict.
#[pyfunction]
fn default_config(py: Python<'_>) -> PyResult<Bound<'_, PyAny>> {
    as_python(py, &TrialConfig::default_plant())
}

/// Checks a configuration (a dict) and gives it back in full (the planner's parameters too).
#[pyfunction]
fn check_config<'py>(py: Python<'py>, config: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
    as_python(py, &config_from(config)?)
}

/// Reads a trial configuration file the way `nbv run --config` does (a bare configuration, a
/// `--metrics` file or a results line), as a dict.
#[pyfunction]
fn load_config(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyAny>> {
    let config = py.detach(|| nbv_lab::files::load_config(&nbv_lab::planners::builtin(), &path).map_err(to_py))?;
    as_python(py, &config)
}

fn experiment_kind(name: &str) -> PyResult<ExperimentKind> {
    name.parse::<ExperimentKind>().map_err(|_| {
        PyValueError::new_err(format!(
            "experiment: unknown experiment {name:?} (expected {})",
            one_of(&ExperimentKind::names())
        ))
    })
}

/// `names` quoted for an error message: `"a", "b" or "c"`.
fn one_of(names: &[&str]) -> String {
    let quoted: Vec<String> = names.iter().map(|n| format!("{n:?}")).collect();
    match quoted.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => String::new(),
    }
}

fn objective(name: &str) -> PyResult<GainMeasure> {
    name.parse::<GainMeasure>().map_err(|_| {
        PyValueError::new_err(format!(
            "objective: unknown gain measure {name:?} (expected {})",
            one_of(&GainMeasure::names())
        ))
    })
}

fn fidelity(name: &str) -> PyResult<nbv_sim::config::Fidelity> {
    use nbv_sim::config::Fidelity;
    name.parse::<Fidelity>().map_err(|_| {
        PyValueError::new_err(format!("fidelity: unknown fidelity {name:?} (expected {})", one_of(&Fidelity::names())))
    })
}

/// `value` as Python objects (dicts in the fields' order, lists and tuples, floats, ints,
/// strings, `None`): what results and configurations cross the boundary as, every float's bits
/// kept (no text in between).
fn as_python<'py, T: serde::Serialize>(py: Python<'py>, value: &T) -> PyResult<Bound<'py, PyAny>> {
    let value = pythonize::pythonize(py, value).map_err(|e| PyRuntimeError::new_err(format!("serialising: {e}")))?;
    lists_for_tuples(value)
}

/// `value` with every tuple a list: serde writes fixed-size arrays (`[f64; 3]`, vectors) as
/// tuples, which pythonize keeps, but a configuration is edited in place (`config["grid_size_m"][2]
/// = 0.5`) and JSON has lists only.
fn lists_for_tuples(value: Bound<'_, PyAny>) -> PyResult<Bound<'_, PyAny>> {
    use pyo3::types::{PyList, PyTuple};
    if let Ok(map) = value.cast::<PyDict>() {
        for (key, item) in map.iter() {
            if item.cast::<PyDict>().is_ok() || item.cast::<PyList>().is_ok() || item.cast::<PyTuple>().is_ok() {
                map.set_item(key, lists_for_tuples(item)?)?;
            }
        }
        Ok(value)
    } else if value.cast::<PyList>().is_ok() || value.cast::<PyTuple>().is_ok() {
        let items: Vec<Bound<'_, PyAny>> =
            value.try_iter()?.map(|item| lists_for_tuples(item?)).collect::<PyResult<_>>()?;
        Ok(PyList::new(value.py(), items)?.into_any())
    } else {
        Ok(value)
    }
}

/// A track as Python sees it: the tracker's estimate with its class and σ as the tracker
/// decides them (majority vote, ties to the fruit node; the covariance's largest eigenvalue).
fn track_dict<'py>(py: Python<'py>, t: &nbv_core::tracker::Track) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("id", t.id)?;
    d.set_item("class", t.class().name())?;
    d.set_item("mean_m", t.mean_m.as_slice().to_vec())?;
    let rows: Vec<Vec<f64>> = (0..3).map(|r| (0..3).map(|c| t.covariance[(r, c)]).collect()).collect();
    d.set_item("covariance_m2", rows)?;
    d.set_item("votes", t.votes.to_vec())?;
    d.set_item("updates", t.updates)?;
    d.set_item("sigma_m", t.sigma_m())?;
    Ok(d)
}

/// Projects a viewpoint onto view constraints as the built-in planners do (p_c clamped into
/// V^C, p_t into the ROI cube): the one projection, `nbv_sim::planner::ViewConstraints::project`.
#[pyfunction]
fn project_viewpoint(
    camera_min_m: [f64; 3],
    camera_max_m: [f64; 3],
    roi_centre_m: [f64; 3],
    roi_edge_m: f64,
    camera_m: [f64; 3],
    target_m: [f64; 3],
) -> ([f64; 3], [f64; 3]) {
    let constraints = nbv_sim::planner::ViewConstraints {
        camera_min_m: camera_min_m.into(),
        camera_max_m: camera_max_m.into(),
        roi: nbv_core::grid::Roi { centre_m: roi_centre_m.into(), edge_m: roi_edge_m },
    };
    let v = constraints.project(&Viewpoint::new(camera_m.into(), target_m.into()));
    (v.camera_m.into(), v.target_m.into())
}

/// A configuration (a dict) with its camera and voxels set to `fidelity`'s (see
/// `nbv_sim::config::Fidelity`).
#[pyfunction]
fn apply_fidelity<'py>(py: Python<'py>, config: &Bound<'py, PyAny>, fidelity: &str) -> PyResult<Bound<'py, PyAny>> {
    let fidelity = self::fidelity(fidelity)?;
    let mut config = config_from(config)?;
    fidelity.apply(&mut config);
    as_python(py, &config)
}

fn scenes(target_radius_m: Option<f64>, plants: Option<PathBuf>) -> PyResult<Scenes> {
    let target_radius_m = match target_radius_m {
        Some(r) => nbv_lab::experiments::parse_target_radius(&r.to_string())
            .map_err(|e| PyValueError::new_err(format!("target_radius_m: {e}")))?,
        None => nbv_sim::config::DEFAULT_OCCLUSION_TARGET_RADIUS_M,
    };
    let plants = nbv_lab::experiments::NodePlants::from_folder(plants.as_deref(), Default::default()).map_err(to_py)?;
    Ok(Scenes { plants, occlusion_target_radius_m: target_radius_m })
}

/// The configuration of an experiment's trial, as a dict (the same scene and start for every
/// planner; its planner is the default, scripted).
#[pyfunction]
#[pyo3(signature = (experiment, trial, seed=0, quick=false, target_radius_m=None, plants=None))]
fn experiment_config<'py>(
    py: Python<'py>,
    experiment: &str,
    trial: i64,
    seed: i64,
    quick: bool,
    target_radius_m: Option<f64>,
    plants: Option<PathBuf>,
) -> PyResult<Bound<'py, PyAny>> {
    let kind = experiment_kind(experiment)?;
    let seed = nbv_lab::experiments::parse_experiment_seed(&seed.to_string())
        .map_err(|e| PyValueError::new_err(format!("seed: {e}")))?;
    let scenes = scenes(target_radius_m, plants)?;
    let n = nbv_lab::experiments::trial_count(kind, quick, &scenes.plants);
    // A negative index is taken as i64 so that its error names the field (an unsigned
    // parameter would make PyO3 raise an OverflowError that names nothing).
    let trial = usize::try_from(trial).ok().filter(|&t| t < n).ok_or_else(|| {
        PyValueError::new_err(format!(
            "trial: the {experiment} experiment{} has trials 0..{n}, got {trial}",
            if quick { " (quick)" } else { "" }
        ))
    })?;
    as_python(py, &nbv_lab::experiments::trial_config(kind, trial, seed, quick, &scenes))
}

/// The number of trials of an experiment (per planner).
#[pyfunction]
#[pyo3(signature = (experiment, quick=false, plants=None))]
fn experiment_trials(experiment: &str, quick: bool, plants: Option<PathBuf>) -> PyResult<usize> {
    let kind = experiment_kind(experiment)?;
    let scenes = scenes(None, plants)?;
    Ok(nbv_lab::experiments::trial_count(kind, quick, &scenes.plants))
}

fn record_target(record: Option<PathBuf>, connect: Option<String>) -> PyResult<RecordTarget> {
    match (record, connect) {
        (Some(_), Some(_)) => Err(PyValueError::new_err("record and connect: give one of them, not both")),
        (Some(path), None) => Ok(RecordTarget::File(path)),
        (None, Some(url)) => Ok(RecordTarget::Connect(url)),
        (None, None) => Ok(RecordTarget::None),
    }
}

/// Runs one trial (its configuration a dict) as `nbv run` does and returns its result as a dict.
#[pyfunction]
#[pyo3(signature = (config, record=None, connect=None, log_images=false))]
fn run_trial<'py>(
    py: Python<'py>,
    config: &Bound<'py, PyAny>,
    record: Option<PathBuf>,
    connect: Option<String>,
    log_images: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let config = config_from(config)?;
    let options =
        RunOptions { record: record_target(record, connect)?, log_images, with_logging: false, single_threaded: true };
    let stop = Arc::new(AtomicBool::new(false));
    let trial_stop = stop.clone();
    let result = interruptible(py, stop, move || {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
        Ok(pool.install(|| nbv_lab::trial::prepare(config, &options, trial_stop)?.run())?)
    })?;
    as_python(py, &result)
}

/// The batch settings both kinds of experiment share.
#[allow(clippy::too_many_arguments)]
fn external_experiment(
    experiment: &str,
    quick: bool,
    seed: i64,
    shard: Option<(usize, usize)>,
    jobs: usize,
    out: Option<PathBuf>,
    target_radius_m: Option<f64>,
    plants: Option<PathBuf>,
    fidelity: &str,
) -> PyResult<ExperimentBatch> {
    let kind = experiment_kind(experiment)?;
    let seed = nbv_lab::experiments::parse_experiment_seed(&seed.to_string())
        .map_err(|e| PyValueError::new_err(format!("seed: {e}")))?;
    if kind == ExperimentKind::Occlusion && plants.is_some() {
        return Err(PyValueError::new_err("plants: the occlusion experiment has no plant"));
    }
    let run = BatchRun { quick, seed, shard, jobs, out, scenes: scenes(target_radius_m, plants)? };
    run.validate().map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(ExperimentBatch { kind, run, fidelity: self::fidelity(fidelity)? })
}

/// Runs an experiment's trials for built-in planners, as `nbv experiment` does, and returns
/// the results file's path.
#[pyfunction]
#[pyo3(signature = (experiment, planners, planner_params=None, quick=false, seed=0, shard=None, jobs=1, out=None, target_radius_m=None, plants=None, fidelity="paper"))]
#[allow(clippy::too_many_arguments)]
fn run_experiment(
    py: Python<'_>,
    experiment: &str,
    planners: Vec<String>,
    planner_params: Option<Bound<'_, PyAny>>,
    quick: bool,
    seed: i64,
    shard: Option<(usize, usize)>,
    jobs: usize,
    out: Option<PathBuf>,
    target_radius_m: Option<f64>,
    plants: Option<PathBuf>,
    fidelity: &str,
) -> PyResult<String> {
    let batch = external_experiment(experiment, quick, seed, shard, jobs, out, target_radius_m, plants, fidelity)?;
    let params = match planner_params {
        Some(params) => {
            reject_non_finite(&params, "planner_params")?;
            Some(
                pythonize::depythonize::<serde_json::Value>(&params)
                    .map_err(|e| PyValueError::new_err(format!("planner_params: {e}")))?,
            )
        }
        None => None,
    };
    let registry = nbv_lab::planners::builtin();
    let specs = nbv_lab::experiments::resolve_planners(&registry, &planners, params.as_ref()).map_err(to_py)?;
    let stop = Arc::new(AtomicBool::new(false));
    let batch_stop = stop.clone();
    let out =
        interruptible(py, stop, move || Ok(nbv_lab::experiments::run_builtin(&registry, &batch, &specs, batch_stop)?))?;
    Ok(out.display().to_string())
}

/// Runs an experiment's trials with a planner written in Python: `plan(session, snapshot)`
/// answers every planned view of every trial (`snapshot` as [`Session.snapshot`] returns it,
/// the answer a proposal tuple). Returns the results file's path.
#[pyfunction]
#[pyo3(signature = (experiment, plan, label, objective="ray_sum", map_margin=0, quick=false, seed=0, shard=None, jobs=1, out=None, target_radius_m=None, plants=None, fidelity="paper"))]
#[allow(clippy::too_many_arguments)]
fn run_external_experiment(
    py: Python<'_>,
    experiment: &str,
    plan: Py<PyAny>,
    label: String,
    objective: &str,
    map_margin: usize,
    quick: bool,
    seed: i64,
    shard: Option<(usize, usize)>,
    jobs: usize,
    out: Option<PathBuf>,
    target_radius_m: Option<f64>,
    plants: Option<PathBuf>,
    fidelity: &str,
) -> PyResult<String> {
    planner_external::validate_label(&label).map_err(|e| PyValueError::new_err(format!("name: {e}")))?;
    let options = SessionOptions { label, objective: self::objective(objective)?, map_margin, ..Default::default() };
    let batch = external_experiment(experiment, quick, seed, shard, jobs, out, target_radius_m, plants, fidelity)?;
    let stop = Arc::new(AtomicBool::new(false));
    let batch_stop = stop.clone();
    let out = interruptible(py, stop, move || {
        let run = |config: TrialConfig| -> nbv_lab::Result<nbv_sim::TrialResult> {
            let session = NativeSession::start(config, &options).map_err(nbv_lab::Error::from)?;
            drive(&plan, session).map_err(nbv_lab::Error::from)
        };
        let registry = nbv_lab::planners::builtin();
        Ok(nbv_lab::experiments::run_external(&registry, &batch, &options.label, &run, batch_stop)?)
    })?;
    Ok(out.display().to_string())
}

/// Drives one session with the Python planner `plan` until the trial ends.
fn drive(plan: &Py<PyAny>, session: NativeSession) -> anyhow::Result<nbv_sim::TrialResult> {
    let session = Python::attach(|py| Py::new(py, session)).map_err(|e| anyhow::anyhow!("{e}"))?;
    loop {
        let outcome = Python::attach(|py| -> PyResult<Option<nbv_sim::TrialResult>> {
            let bound = session.bind(py);
            if let Some(result) = bound.borrow().finished()? {
                return Ok(Some(result));
            }
            let snapshot = bound.borrow().snapshot(py)?;
            let answer = plan.call1(py, (bound.clone(), snapshot))?;
            let proposal = proposal_of(answer.bind(py))?;
            bound.borrow().answer(py, proposal)?;
            Ok(None)
        });
        match outcome {
            Ok(Some(result)) => return Ok(result),
            Ok(None) => {}
            Err(e) => {
                // The traceback is the user's to read: it goes into the trial's error.
                let text = Python::attach(|py| traceback_text(py, &e));
                return Err(anyhow::anyhow!("the Python planner raised an exception:\n{text}"));
            }
        }
    }
}

/// The exception with its Python traceback, as Python prints it.
fn traceback_text(py: Python<'_>, e: &PyErr) -> String {
    let formatted = py.import("traceback").and_then(|tb| {
        tb.call_method1("format_exception", (e.get_type(py), e.value(py), e.traceback(py)))
            .and_then(|lines| lines.extract::<Vec<String>>())
    });
    match formatted {
        Ok(lines) => lines.concat(),
        Err(_) => e.to_string(),
    }
}

fn finite_point(name: &str, value: &Bound<'_, PyAny>) -> PyResult<nalgebra::Vector3<f64>> {
    let values: Vec<f64> = value.extract().map_err(|_| {
        PyTypeError::new_err(format!("{name}: expected a sequence of 3 floats, got {}", type_name(value)))
    })?;
    if values.len() != 3 {
        return Err(PyValueError::new_err(format!("{name}: expected 3 coordinates, got {}", values.len())));
    }
    if let Some(bad) = values.iter().find(|v| !v.is_finite()) {
        return Err(PyValueError::new_err(format!("{name}: coordinates must be finite, got {bad}")));
    }
    Ok(nalgebra::Vector3::new(values[0], values[1], values[2]))
}

fn type_name(value: &Bound<'_, PyAny>) -> String {
    value.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "an unknown type".into())
}

/// A viewpoint from its camera position and target, both finite and distinct.
fn viewpoint(camera: &Bound<'_, PyAny>, target: &Bound<'_, PyAny>) -> PyResult<Viewpoint> {
    let v = Viewpoint::new(finite_point("camera_m", camera)?, finite_point("target_m", target)?);
    v.validate().map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(v)
}

/// A planner's answer: `None` (stay), `"stop"`, or `(camera_m, target_m)`.
fn proposal_of(answer: &Bound<'_, PyAny>) -> PyResult<Proposal> {
    if answer.is_none() {
        return Ok(Proposal::Stay);
    }
    if let Ok(word) = answer.extract::<String>() {
        return match word.as_str() {
            "stop" => Ok(Proposal::Stop),
            "stay" => Ok(Proposal::Stay),
            _ => Err(PyValueError::new_err(format!("a planner answers a viewpoint, None or \"stop\", got {word:?}"))),
        };
    }
    let (camera, target): (Bound<'_, PyAny>, Bound<'_, PyAny>) = answer.extract().map_err(|_| {
        PyTypeError::new_err(format!(
            "a planner answers a viewpoint (camera_m, target_m), None or \"stop\", got {}",
            type_name(answer)
        ))
    })?;
    Ok(Proposal::Move(viewpoint(&camera, &target)?))
}

/// Where a native session stands.
enum SessionState {
    Planning(Box<Snapshot>),
    Finished(Box<nbv_sim::TrialResult>),
}

/// A stepwise trial: the app runs on a thread of its own with the external planner in the
/// planner's seat, and waits at each planned view for this object's answer.
#[pyclass(module = "gradient_nbv._native", name = "Session")]
struct NativeSession {
    inner: Mutex<(Session, SessionState)>,
}

impl NativeSession {
    fn start(config: TrialConfig, options: &SessionOptions) -> anyhow::Result<Self> {
        let (session, step) = Session::start(config, options)?;
        Ok(Self { inner: Mutex::new((session, state_of(step))) })
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, (Session, SessionState)> {
        self.inner.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    fn finished(&self) -> PyResult<Option<nbv_sim::TrialResult>> {
        Ok(match &self.lock().1 {
            SessionState::Finished(result) => Some((**result).clone()),
            SessionState::Planning(_) => None,
        })
    }

    fn answer(&self, py: Python<'_>, proposal: Proposal) -> PyResult<()> {
        py.detach(|| {
            let mut guard = self.lock();
            if let SessionState::Finished(_) = guard.1 {
                return Err(PyRuntimeError::new_err("the trial is over: no view waits for a plan"));
            }
            let step = guard.0.propose(proposal).map_err(to_py)?;
            guard.1 = state_of(step);
            Ok(())
        })
    }
}

fn state_of(step: Step) -> SessionState {
    match step {
        Step::Planning(s) => SessionState::Planning(s),
        Step::Finished(r) => SessionState::Finished(r),
    }
}

/// A snapshot as Python sees it: dicts for its metrics and tracks, numpy for the map and images.
fn snapshot_dict<'py>(py: Python<'py>, s: &Snapshot) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("index", s.index)?;
    d.set_item("viewpoint", (s.viewpoint.camera_m.as_slice().to_vec(), s.viewpoint.target_m.as_slice().to_vec()))?;
    d.set_item("records", as_python(py, &s.records)?)?;
    let tracks = pyo3::types::PyList::empty(py);
    for t in &s.tracks {
        tracks.append(track_dict(py, t)?)?;
    }
    d.set_item("tracks", tracks)?;
    d.set_item("target_track", s.target_track)?;
    let c = &s.constraints;
    d.set_item(
        "constraints",
        (
            c.camera_min_m.as_slice().to_vec(),
            c.camera_max_m.as_slice().to_vec(),
            c.roi.centre_m.as_slice().to_vec(),
            c.roi.edge_m,
        ),
    )?;
    d.set_item("utility_calls", s.utility_calls)?;
    d.set_item("motion_failures", s.motion_failures)?;
    let m = &s.map;
    let map = PyDict::new(py);
    map.set_item("origin_m", m.origin_m.to_vec())?;
    map.set_item("resolution_m", m.resolution_m)?;
    map.set_item("occupancy", array3(py, &m.occupancy, m.dims)?)?;
    map.set_item("semantic", array3(py, &m.semantic, m.dims)?)?;
    map.set_item("observed", array3(py, &m.observed, m.dims)?)?;
    map.set_item("in_roi", array3(py, &m.in_roi, m.dims)?)?;
    d.set_item("map", map)?;
    if let Some(im) = &s.images {
        let images = PyDict::new(py);
        let (h, w) = (im.height, im.width);
        images.set_item("rgb", PyArray1::from_slice(py, &im.rgb).reshape([h, w, 3])?)?;
        images.set_item("depth_m", PyArray1::from_slice(py, &im.depth_m).reshape([h, w])?)?;
        images.set_item("nodes", PyArray1::from_slice(py, &im.nodes).reshape([h, w])?)?;
        d.set_item("images", images)?;
    }
    Ok(d)
}

fn array3<'py, T: numpy::Element + Copy>(py: Python<'py>, data: &[T], dims: [usize; 3]) -> PyResult<Bound<'py, PyAny>> {
    let flat = PyArray1::from_slice(py, data);
    Ok(flat.reshape(dims)?.into_any())
}

#[pymethods]
impl NativeSession {
    /// Starts a trial from its configuration (a dict) and runs it to its first planned view.
    #[new]
    #[pyo3(signature = (config, label="python", objective="ray_sum", map_margin=0, record=None, connect=None, log_images=false, images=false, score_views=true))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        config: &Bound<'_, PyAny>,
        label: &str,
        objective: &str,
        map_margin: usize,
        record: Option<PathBuf>,
        connect: Option<String>,
        log_images: bool,
        images: bool,
        score_views: bool,
    ) -> PyResult<Self> {
        planner_external::validate_label(label).map_err(|e| PyValueError::new_err(format!("name: {e}")))?;
        let options = SessionOptions {
            label: label.into(),
            objective: self::objective(objective)?,
            map_margin,
            record: record_target(record, connect)?,
            log_images,
            images,
            score_views,
        };
        let config = config_from(config)?;
        py.detach(|| Self::start(config, &options)).map_err(to_py)
    }

    /// True once the trial is over.
    #[getter]
    fn done(&self) -> bool {
        matches!(self.lock().1, SessionState::Finished(_))
    }

    /// The view waiting for a plan: a dict with the JSON of its metrics, tracks and constraints
    /// and the map as numpy arrays; `None` once the trial is over.
    fn snapshot<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let guard = self.lock();
        let SessionState::Planning(s) = &guard.1 else { return Ok(None) };
        snapshot_dict(py, s).map(Some)
    }

    /// The trial's last view, as [`snapshot`](Self::snapshot) gives views, once it is taken
    /// (nothing is planned from it); else `None`.
    fn last_view<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyDict>>> {
        let guard = self.lock();
        match guard.0.last_view() {
            Some(s) => snapshot_dict(py, s).map(Some),
            None => Ok(None),
        }
    }

    /// The trial's result as a dict once it is over, else `None`.
    fn result<'py>(&self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        match &self.lock().1 {
            SessionState::Finished(r) => as_python(py, &**r).map(Some),
            SessionState::Planning(_) => Ok(None),
        }
    }

    /// Evaluates the utility at a viewpoint on the current map (counted in `utility_calls`):
    /// the `Utility` as a dict.
    #[pyo3(signature = (camera_m, target_m, objective="ray_sum", gradient=true, prior_margin_m=0.0))]
    fn utility(
        &self,
        py: Python<'_>,
        camera_m: &Bound<'_, PyAny>,
        target_m: &Bound<'_, PyAny>,
        objective: &str,
        gradient: bool,
        prior_margin_m: f64,
    ) -> PyResult<Py<PyAny>> {
        let viewpoint = viewpoint(camera_m, target_m)?;
        let measure = self::objective(objective)?;
        if !(prior_margin_m.is_finite() && prior_margin_m >= 0.0) {
            return Err(PyValueError::new_err(format!(
                "prior_margin_m: must be a finite number ≥ 0, got {prior_margin_m}"
            )));
        }
        let query = UtilityQuery { viewpoint, measure, gradient, prior_margin_m };
        py.detach(|| {
            let mut guard = self.lock();
            if let SessionState::Finished(_) = guard.1 {
                return Err(PyRuntimeError::new_err("the trial is over: its map is no longer planned on"));
            }
            guard.0.utility(query).map_err(to_py)
        })
        .and_then(|u| Ok(as_python(py, &u)?.unbind()))
    }

    /// Whether the carrier can take the camera to a viewpoint now: `None` when it can, else the
    /// refusal's reason (counted as a motion failure).
    fn reachable(
        &self,
        py: Python<'_>,
        camera_m: &Bound<'_, PyAny>,
        target_m: &Bound<'_, PyAny>,
    ) -> PyResult<Option<String>> {
        let viewpoint = viewpoint(camera_m, target_m)?;
        py.detach(|| {
            let mut guard = self.lock();
            if let SessionState::Finished(_) = guard.1 {
                return Err(PyRuntimeError::new_err("the trial is over: the camera no longer moves"));
            }
            guard.0.reachable(viewpoint).map(|r| r.err().map(|f| f.to_string())).map_err(to_py)
        })
    }

    /// Answers the view waiting for a plan (`(camera_m, target_m)`, `None` to stay, or
    /// `"stop"`) and runs the trial to its next planned view or its end.
    fn propose(&self, py: Python<'_>, answer: &Bound<'_, PyAny>) -> PyResult<()> {
        let proposal = proposal_of(answer)?;
        self.answer(py, proposal)
    }

    /// Ends the trial now, keeping the views taken so far (its result is marked incomplete).
    fn stop(&self, py: Python<'_>) -> PyResult<()> {
        py.detach(|| {
            let mut guard = self.lock();
            if let SessionState::Planning(_) = guard.1 {
                let result = guard.0.stop().map_err(to_py)?;
                guard.1 = SessionState::Finished(Box::new(result));
            }
            Ok(())
        })
    }
}

/// Answers every session's planned view and runs them to their next views at the same time,
/// each world on its own thread (a vector environment's step). `answers[i]` is session i's
/// answer, as `Session.propose` takes it. Every answer is read before any world moves.
#[pyfunction]
fn step_all(py: Python<'_>, sessions: Vec<PyRef<'_, NativeSession>>, answers: Vec<Bound<'_, PyAny>>) -> PyResult<()> {
    if sessions.len() != answers.len() {
        return Err(PyValueError::new_err(format!(
            "answers: {} answers for {} sessions",
            answers.len(),
            sessions.len()
        )));
    }
    let proposals: Vec<Proposal> = answers.iter().map(|a| proposal_of(a)).collect::<PyResult<_>>()?;
    let sessions: Vec<&NativeSession> = sessions.iter().map(|s| &**s).collect();
    for (i, a) in sessions.iter().enumerate() {
        if let Some(j) = sessions[..i].iter().position(|b| std::ptr::eq(*a, *b)) {
            return Err(PyValueError::new_err(format!("sessions: session {i} is session {j} again")));
        }
    }
    py.detach(|| {
        let mut guards: Vec<_> = sessions.iter().map(|s| s.lock()).collect();
        for (i, guard) in guards.iter().enumerate() {
            if let SessionState::Finished(_) = guard.1 {
                return Err(PyRuntimeError::new_err(format!(
                    "session {i}: the trial is over: no view waits for a plan"
                )));
            }
        }
        for (guard, proposal) in guards.iter_mut().zip(proposals) {
            guard.0.send_proposal(proposal).map_err(to_py)?;
        }
        for guard in guards.iter_mut() {
            let step = guard.0.wait().map_err(to_py)?;
            guard.1 = state_of(step);
        }
        Ok(())
    })
}

/// The native half of the `gradient_nbv` package.
#[pymodule]
#[pyo3(name = "_native")]
fn native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(default_config, m)?)?;
    m.add_function(wrap_pyfunction!(check_config, m)?)?;
    m.add_function(wrap_pyfunction!(load_config, m)?)?;
    m.add_function(wrap_pyfunction!(experiment_config, m)?)?;
    m.add_function(wrap_pyfunction!(experiment_trials, m)?)?;
    m.add_function(wrap_pyfunction!(run_trial, m)?)?;
    m.add_function(wrap_pyfunction!(apply_fidelity, m)?)?;
    m.add_function(wrap_pyfunction!(step_all, m)?)?;
    m.add_function(wrap_pyfunction!(run_experiment, m)?)?;
    m.add_function(wrap_pyfunction!(run_external_experiment, m)?)?;
    m.add_function(wrap_pyfunction!(project_viewpoint, m)?)?;
    m.add_class::<NativeSession>()?;
    m.add("FIDELITIES", nbv_sim::config::Fidelity::names())?;
    m.add("OBJECTIVES", GainMeasure::names())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    Ok(())
}
