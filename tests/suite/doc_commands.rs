//! Every shell block of the README, the user pages and python/README.md runs: its commands, in
//! page order, in one scratch directory, with `nbv` the binary under test (and `cargo run
//! --release` the same binary without arguments), so a broken example fails the suite.
//!
//! A block runs unless the line above its fence is a marker saying why not:
//! `<!-- example: long: … -->` for commands that take minutes (a full experiment, a training
//! run), `<!-- example: not run: … -->` for what cannot run here (a package install, a batch
//! script, a viewer to connect to). A block without a marker may hold only `nbv` commands.
//! A command already run by an earlier block runs once.

use std::path::PathBuf;
use std::process::Command;

use crate::common;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The pages whose shell blocks are run: the README, docs/*.md (not the dated notebook, which
/// quotes the commands of its day) and the Python package's README.
fn pages() -> Vec<PathBuf> {
    let mut pages = vec![root().join("README.md")];
    let mut docs: Vec<PathBuf> = std::fs::read_dir(root().join("docs"))
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    docs.sort();
    pages.extend(docs);
    pages.push(root().join("python/README.md"));
    pages
}

/// A fenced shell block: the line of its fence (1-based), the marker above it, its commands.
#[derive(Debug, PartialEq)]
struct ShellBlock {
    line: usize,
    marker: Option<Marker>,
    commands: Vec<String>,
}

/// Why a block is not run.
#[derive(Debug, PartialEq)]
enum Marker {
    Long(String),
    NotRun(String),
}

fn marker_of(line: &str) -> Option<Marker> {
    let inner = line.trim().strip_prefix("<!-- example:")?.strip_suffix("-->")?.trim();
    if let Some(why) = inner.strip_prefix("long:") {
        Some(Marker::Long(why.trim().to_string()))
    } else {
        inner.strip_prefix("not run").map(|why| Marker::NotRun(why.trim_start_matches(':').trim().to_string()))
    }
}

/// The shell blocks (```sh, ```bash, ```shell, ```console) of a page, with their commands:
/// comments cut, backslash continuations joined, blank and comment-only lines dropped.
fn shell_blocks(text: &str) -> Vec<ShellBlock> {
    let lines: Vec<&str> = text.lines().collect();
    let mut blocks = Vec::new();
    let mut i = 0;
    while i < lines.len() {
        let fence = lines[i].trim();
        let lang = fence.strip_prefix("```").map(str::trim);
        if !matches!(lang, Some("sh" | "bash" | "shell" | "console")) {
            if lang.is_some() {
                // Skip another language's block whole, so its lines are not read as fences.
                i += 1;
                while i < lines.len() && !lines[i].trim().starts_with("```") {
                    i += 1;
                }
            }
            i += 1;
            continue;
        }
        let marker = lines[..i].iter().rev().find(|l| !l.trim().is_empty()).and_then(|l| marker_of(l));
        let start = i + 1;
        let mut commands = Vec::new();
        let mut pending = String::new();
        i += 1;
        while i < lines.len() && !lines[i].trim().starts_with("```") {
            let line = lines[i].trim();
            let code = if line.starts_with('#') { "" } else { line.split(" #").next().unwrap_or(line).trim_end() };
            if let Some(head) = code.strip_suffix('\\') {
                pending.push_str(head);
            } else {
                pending.push_str(code);
                if !pending.trim().is_empty() {
                    commands.push(pending.trim().to_string());
                }
                pending.clear();
            }
            i += 1;
        }
        blocks.push(ShellBlock { line: start, marker, commands });
        i += 1;
    }
    blocks
}

/// The command as the test runs it: `cargo run --release [-- ARGS]` is the binary itself.
fn as_run(command: &str) -> Option<String> {
    if let Some(rest) = command.strip_prefix("cargo run --release") {
        let args = rest.trim().strip_prefix("--").unwrap_or(rest).trim();
        return Some(format!("nbv {args}").trim().to_string());
    }
    (command == "nbv" || command.starts_with("nbv ")).then(|| command.to_string())
}

#[test]
fn the_block_reader_finds_markers_commands_and_continuations() {
    let page = "text\n```python\nx = 1  # ```sh\n```\n<!-- example: long: minutes -->\n```sh\nnbv bench   # figures\n```\n\n```bash\n# a comment\nnbv run \\\n  --views 2\ncargo run --release\n```\n<!-- example: not run: a viewer -->\n\n```sh\nnbv run --connect x\n```\n";
    let blocks = shell_blocks(page);
    assert_eq!(blocks.len(), 3, "{blocks:?}");
    assert_eq!(blocks[0].marker, Some(Marker::Long("minutes".into())));
    assert_eq!(blocks[0].commands, ["nbv bench"]);
    assert_eq!(blocks[1].marker, None);
    assert_eq!(blocks[1].commands, ["nbv run --views 2", "cargo run --release"]);
    assert_eq!(blocks[2].marker, Some(Marker::NotRun("a viewer".into())));
    assert_eq!(as_run("cargo run --release").as_deref(), Some("nbv"));
    assert_eq!(as_run("cargo run --release -- run --views 2").as_deref(), Some("nbv run --views 2"));
    assert_eq!(as_run("pip install ./python"), None);
}

#[test]
fn every_shell_block_of_the_docs_runs() {
    let dir = common::scratch_dir("doc-commands");
    // `nbv` on the PATH is the binary under test; the repository's assets are where a command
    // run from the repository's root finds them.
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    std::os::unix::fs::symlink(env!("CARGO_BIN_EXE_nbv"), bin.join("nbv")).unwrap();
    std::os::unix::fs::symlink(root().join("assets"), dir.join("assets")).unwrap();
    let path = format!("{}:{}", bin.display(), std::env::var("PATH").unwrap_or_default());
    let mut ran: Vec<String> = Vec::new();
    let mut failures = Vec::new();
    let mut skipped = 0;
    for page in pages() {
        let text = std::fs::read_to_string(&page).unwrap();
        let name = page.strip_prefix(root()).unwrap_or(&page).display().to_string();
        for block in shell_blocks(&text) {
            match &block.marker {
                Some(Marker::Long(why) | Marker::NotRun(why)) => {
                    assert!(!why.is_empty(), "{name}:{}: a marker says why the block is not run", block.line);
                    skipped += 1;
                    continue;
                }
                None => {}
            }
            for command in &block.commands {
                let Some(run) = as_run(command) else {
                    failures.push(format!(
                        "{name}:{}: `{command}` is not an nbv command: mark the block <!-- example: not run: why -->",
                        block.line
                    ));
                    continue;
                };
                if ran.contains(&run) {
                    continue;
                }
                let out = Command::new("bash")
                    .arg("-c")
                    .arg(&run)
                    .current_dir(&*dir)
                    .env("PATH", &path)
                    .output()
                    .expect("bash runs");
                if !out.status.success() {
                    let stderr = String::from_utf8_lossy(&out.stderr);
                    let last = stderr.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("");
                    failures.push(format!("{name}:{}: `{command}` failed ({}): {last}", block.line, out.status));
                }
                ran.push(run);
            }
        }
    }
    eprintln!("{} documented commands ran, {skipped} marked blocks skipped", ran.len());
    assert!(ran.len() >= 10, "only {} commands ran: the block reader is broken", ran.len());
    assert!(skipped >= 5, "only {skipped} marked blocks: the marker reader is broken");
    assert!(failures.is_empty(), "{} documented commands fail:\n{}", failures.len(), failures.join("\n"));
}
