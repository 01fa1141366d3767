//! The Python package's test suite (python/tests), run by `cargo test --release`: so the one
//! test command covers the Rust and the Python code.
//!
//! The harness makes a virtual environment in `target/pyenv` with the pinned packages of
//! `python/test-requirements.txt` (from PyPI; again only when that file changes), builds and
//! installs the package into it with `maturin develop --release` (into this same target
//! directory, so it reuses what `cargo test --release` compiled), and runs pytest. pytest's
//! summary line is kept in `target/pytest-summary.txt` for `.ci/run`'s count.

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// Runs `cmd`, failing the test with its output when it fails.
fn run(cmd: &mut Command, what: &str) -> String {
    let out = cmd.output().unwrap_or_else(|e| panic!("{what}: cannot start: {e}"));
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{what} failed ({}):\n{text}", out.status);
    text
}

/// The environment's Python, with the pinned packages installed.
fn environment(target: &Path) -> PathBuf {
    let env = target.join("pyenv");
    let python = env.join("bin").join("python");
    let requirements = root().join("python").join("test-requirements.txt");
    let wanted = std::fs::read_to_string(&requirements).expect("python/test-requirements.txt");
    let stamp = env.join("installed-requirements.txt");
    if !python.exists() {
        let interpreter = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
        run(Command::new(&interpreter).args(["-m", "venv"]).arg(&env), "creating the test environment");
    }
    if std::fs::read_to_string(&stamp).ok().as_deref() != Some(wanted.as_str()) {
        run(
            Command::new(&python)
                .args(["-m", "pip", "install", "--quiet", "--disable-pip-version-check", "-r"])
                .arg(&requirements),
            "installing the test requirements",
        );
        std::fs::write(&stamp, &wanted).expect("writing the environment's stamp");
    }
    python
}

#[test]
fn the_python_package_passes_its_test_suite() {
    let root = root();
    let target = std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| root.join("target"), PathBuf::from);
    let python = environment(&target);
    let bin = python.parent().unwrap().to_path_buf();
    let path = std::env::join_paths(
        std::iter::once(bin.clone()).chain(std::env::split_paths(&std::env::var_os("PATH").unwrap_or_default())),
    )
    .unwrap();
    run(
        Command::new(bin.join("maturin"))
            .args(["develop", "--release", "--quiet"])
            .current_dir(root.join("python"))
            .env("VIRTUAL_ENV", python.parent().unwrap().parent().unwrap())
            .env("PATH", &path)
            .env("CARGO_TARGET_DIR", &target),
        "building the package (maturin develop --release)",
    );
    let out = Command::new(&python)
        .args(["-m", "pytest", "-q", "-p", "no:cacheprovider", "tests"])
        .current_dir(root.join("python"))
        .env("PATH", &path)
        .output()
        .expect("cannot start pytest");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    let summary = text
        .lines()
        .rev()
        .find(|l| l.contains(" passed") || l.contains(" failed") || l.contains(" error"))
        .unwrap_or("");
    let _ = std::fs::write(target.join("pytest-summary.txt"), format!("{summary}\n"));
    println!("{text}");
    assert!(out.status.success(), "pytest failed ({}):\n{text}", out.status);
}
