//! Helpers shared by the end-to-end tests: running the real `nbv` binary and reading recordings.

#![allow(dead_code)]

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// A fresh, empty directory for one test, removed when the test passes (kept, with its
/// recordings and metrics, when it fails, so the failure can be looked at).
pub fn scratch_dir(name: &str) -> ScratchDir {
    let dir = std::env::temp_dir().join(format!("nbv-e2e-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    ScratchDir(dir)
}

/// See [`scratch_dir`].
pub struct ScratchDir(PathBuf);

impl std::ops::Deref for ScratchDir {
    type Target = Path;

    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for ScratchDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// The `nbv` command.
pub fn nbv() -> Command {
    Command::new(env!("CARGO_BIN_EXE_nbv"))
}

/// Runs `nbv` with `args`, returning its output.
pub fn run(args: &[&str]) -> Output {
    nbv().args(args).output().expect("nbv runs")
}

/// Runs `nbv` with `args`, returning its exit code and the `error:` lines it printed, each
/// checked to state every cause once ([`assert_each_cause_once`]).
pub fn errors_of(args: &[&str]) -> (Option<i32>, Vec<String>) {
    let out = run(args);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let errors: Vec<String> = stderr.lines().filter(|l| l.starts_with("error:")).map(str::to_string).collect();
    for e in &errors {
        assert_each_cause_once(e);
    }
    (out.status.code(), errors)
}

/// Fails when a segment of an `error:` line (the parts between `: `) comes twice, as when an
/// error both prints its cause and returns it as its `source()`, so that the chain repeats it.
/// Segments under 12 characters (a field name, `got 0`) may well repeat by right.
pub fn assert_each_cause_once(line: &str) {
    let segments: Vec<&str> = line.split(": ").map(str::trim).filter(|s| s.len() >= 12).collect();
    for (i, a) in segments.iter().enumerate() {
        assert!(!segments[i + 1..].contains(a), "{a:?} is said twice in {line:?}");
    }
}

/// Entity paths present in an `.rrd` file (decoding it fully; fails on a corrupt file).
pub fn entity_paths(path: &Path) -> BTreeSet<String> {
    rows_per_path(path).into_keys().collect()
}

/// Parses the `--metrics` JSON.
pub fn metrics(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("metrics written")).expect("valid JSON")
}

/// True when the official `rerun` CLI is on PATH (optional extra check).
pub fn rerun_cli_available() -> bool {
    Command::new("rerun").arg("--version").output().map(|o| o.status.success()).unwrap_or(false)
}

/// Rows logged per entity path in an `.rrd` file (static and temporal alike).
pub fn rows_per_path(path: &Path) -> std::collections::BTreeMap<String, usize> {
    let file = std::io::BufReader::new(std::fs::File::open(path).expect("recording exists"));
    let mut out = std::collections::BTreeMap::new();
    for msg in re_log_encoding::rrd::DecoderApp::decode_lazy(file) {
        let msg = msg.expect("the recording decodes");
        if let re_log_types::LogMsg::ArrowMsg(_, arrow) = &msg {
            let chunk = re_chunk::Chunk::from_arrow_msg(arrow).expect("a valid chunk");
            *out.entry(chunk.entity_path().to_string()).or_insert(0) += chunk.num_rows();
        }
    }
    out
}

/// The blueprint a recording carries: the entity paths of its blueprint store, and whether an
/// activation command makes it the active and default layout.
pub fn blueprint_of(path: &Path) -> (BTreeSet<String>, bool) {
    let file = std::io::BufReader::new(std::fs::File::open(path).expect("recording exists"));
    let (mut paths, mut activated) = (BTreeSet::new(), false);
    for msg in re_log_encoding::rrd::DecoderApp::decode_lazy(file) {
        match msg.expect("the recording decodes") {
            re_log_types::LogMsg::ArrowMsg(store, arrow) if store.is_blueprint() => {
                let chunk = re_chunk::Chunk::from_arrow_msg(&arrow).expect("a valid chunk");
                paths.insert(chunk.entity_path().to_string());
            }
            re_log_types::LogMsg::BlueprintActivationCommand(cmd) => {
                activated |= cmd.make_active && cmd.make_default;
            }
            _ => {}
        }
    }
    (paths, activated)
}
