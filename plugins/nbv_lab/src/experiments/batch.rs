//! Running a batch of independent jobs (trials, scans) on every core, one JSON line appended to
//! a results file per finished job, so a stopped or failed batch resumes where it was.

use std::collections::HashSet;
use std::fs::OpenOptions;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::trial;

/// A countable noun, singular and plural, for progress and summary lines.
#[derive(Clone, Copy, Debug)]
pub struct Noun {
    /// "trial".
    pub one: &'static str,
    /// "trials".
    pub many: &'static str,
}

impl Noun {
    /// A batch of trials.
    pub const TRIALS: Noun = Noun { one: "trial", many: "trials" };
    /// A batch of plant scans.
    pub const SCANS: Noun = Noun { one: "scan", many: "scans" };

    /// The form for `n` of them: "trial" for 1, "trials" otherwise.
    pub fn for_count(self, n: usize) -> &'static str {
        if n == 1 {
            self.one
        } else {
            self.many
        }
    }

    /// "1 trial", "2 trials".
    pub fn count(self, n: usize) -> String {
        format!("{n} {}", self.for_count(n))
    }
}

/// Runs `run` on every job of `pending`, `jobs` at a time, each inside its own one-thread rayon
/// pool, appending each result to `out` as one JSON line the moment it is done. `what` names
/// the jobs in messages ("trials"), `describe` one job in an error, and `progress` gives the
/// progress bar's message after each result.
///
/// Each job runs on one core with Bevy's systems on that same thread: the batch's parallelism
/// is across jobs, so no core waits on another one's hand-off (with shared pools the two cores
/// were ~88 % busy).
///
/// Who stops it: with `stop` `None`, the command line's Ctrl-C (a first one lets the running
/// jobs finish, and each failure goes to standard error as it comes); with `Some(flag)`, a
/// library caller that owns the process's Ctrl-C (the Python package) sets the flag, and every
/// failure, in order, is the returned error's text.
#[allow(clippy::too_many_arguments)]
pub fn run_batch<J: Sync, L: Serialize + Send>(
    pending: &[J],
    jobs: usize,
    out: &Path,
    what: Noun,
    run: impl Fn(&J) -> Result<L> + Sync,
    describe: impl Fn(&J) -> String + Sync,
    progress: impl Fn(&L) -> String + Sync,
    stop: Option<&AtomicBool>,
) -> Result<crate::Finished> {
    let Some(stop) = stop else {
        let stop = trial::stop_on_ctrl_c("finishing the running jobs, then stopping (Ctrl-C again to abort)…");
        let (finished, failures) = run_jobs(pending, jobs, out, what, run, describe, progress, &stop)?;
        for f in &failures {
            eprintln!("error: {f}");
        }
        if !failures.is_empty() {
            bail!("{} failed", what.count(failures.len()));
        }
        return Ok(finished);
    };
    let (finished, failures) = run_jobs(pending, jobs, out, what, run, describe, progress, stop)?;
    if !failures.is_empty() {
        bail!("{} failed:\n{}", what.count(failures.len()), failures.join("\n"));
    }
    Ok(finished)
}

/// The batch's work: the jobs' outcome and every failure's text.
#[allow(clippy::too_many_arguments)]
fn run_jobs<J: Sync, L: Serialize + Send>(
    pending: &[J],
    jobs: usize,
    out: &Path,
    what: Noun,
    run: impl Fn(&J) -> Result<L> + Sync,
    describe: impl Fn(&J) -> String + Sync,
    progress: impl Fn(&L) -> String + Sync,
    stop: &AtomicBool,
) -> Result<(crate::Finished, Vec<String>)> {
    if jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let mut handle = OpenOptions::new()
        .create(true)
        .append(true)
        .open(out)
        .with_context(|| format!("cannot write {}", out.display()))?;
    // A batch killed mid-write leaves a torn last line: start the next record on a new line.
    if std::fs::read(out).map(|b| b.last().is_some_and(|c| *c != b'\n')).unwrap_or(false) {
        writeln!(handle).with_context(|| format!("cannot write {}", out.display()))?;
    }
    let file = Mutex::new(handle);
    let bar = ProgressBar::new(pending.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(&format!(
            "{{spinner}} [{{elapsed_precise}}] {{bar:40}} {{pos}}/{{len}} {} · ETA {{eta}} · {{msg}}",
            what.for_count(pending.len())
        ))
        .expect("valid template"),
    );
    let next = AtomicUsize::new(0);
    let failures = Mutex::new(Vec::new());
    let started = std::time::Instant::now();
    std::thread::scope(|scope| -> Result<()> {
        for _ in 0..jobs {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().context("cannot start a job thread")?;
            let (next, file, failures, bar, run, describe, progress) =
                (&next, &file, &failures, &bar, &run, &describe, &progress);
            scope.spawn(move || loop {
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(job) = pending.get(i) else { break };
                match pool.install(|| run(job)) {
                    Ok(line) => {
                        let json = serde_json::to_string(&line).expect("serialisable");
                        let mut f = file.lock().expect("results lock");
                        if let Err(e) = writeln!(f, "{json}").and_then(|_| f.flush()) {
                            failures.lock().expect("lock").push(format!("{}: cannot write: {e}", describe(job)));
                        }
                        drop(f);
                        bar.set_message(progress(&line));
                    }
                    Err(e) => failures.lock().expect("lock").push(format!("{}: {e:#}", describe(job))),
                }
                bar.inc(1);
            });
        }
        Ok(())
    })?;
    bar.finish_and_clear();
    let failures = failures.into_inner().expect("lock");
    let ran = next.load(Ordering::Relaxed).min(pending.len());
    eprintln!("ran {} in {:.1} s; results in {}", what.count(ran), started.elapsed().as_secs_f64(), out.display());
    let finished = if stop.load(Ordering::Relaxed) && ran < pending.len() {
        crate::Finished::Interrupted
    } else {
        crate::Finished::Completed
    };
    Ok((finished, failures))
}

/// The keys of the jobs already in the results file `path` (none when it does not exist): each
/// line's key, as `key_of` reads it; a line it cannot read (a torn last line) is skipped.
pub fn done_keys<K: std::hash::Hash + Eq>(path: &Path, key_of: impl Fn(&str) -> Option<K>) -> Result<HashSet<K>> {
    let mut keys = HashSet::new();
    if !path.exists() {
        return Ok(keys);
    }
    let f = std::fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    for line in BufReader::new(f).lines() {
        if let Some(k) = key_of(&line?) {
            keys.insert(k);
        }
    }
    Ok(keys)
}

/// Reads the result lines of every file in `paths`, in order, keeping the first of those with
/// the same `key`; blank lines are skipped, and a line `parse` cannot read is skipped with a
/// warning naming its file and line.
pub fn read_lines<L, K: std::hash::Hash + Eq, E: std::fmt::Display>(
    paths: &[PathBuf],
    parse: impl Fn(&str) -> Result<L, E>,
    key: impl Fn(&L) -> K,
) -> Result<Vec<L>> {
    let mut seen = HashSet::new();
    let mut out = Vec::new();
    for p in paths {
        let f = std::fs::File::open(p).with_context(|| format!("cannot read {}", p.display()))?;
        for (i, line) in BufReader::new(f).lines().enumerate() {
            let line = line?;
            if line.trim().is_empty() {
                continue;
            }
            match parse(&line) {
                Ok(l) => {
                    if seen.insert(key(&l)) {
                        out.push(l);
                    }
                }
                Err(e) => eprintln!("warning: {}:{}: skipping an unreadable line ({e})", p.display(), i + 1),
            }
        }
    }
    Ok(out)
}

/// How a command ended when it did not fail.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Finished {
    /// It did all it was asked.
    Completed,
    /// Ctrl-C stopped it; what was done is written (exit status 130, as shells report SIGINT).
    Interrupted,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_count_of_one_is_singular() {
        assert_eq!(Noun::TRIALS.count(1), "1 trial");
        assert_eq!(Noun::TRIALS.count(0), "0 trials");
        assert_eq!(Noun::SCANS.count(15), "15 scans");
    }
}
