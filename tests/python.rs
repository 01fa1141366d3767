//! The Python package's test suite (python/tests), run by `cargo test --release`: so the one
//! test command covers the Rust and the Python code.
//!
//! The harness makes a virtual environment in `target/pyenv` with the pinned packages of
//! `python/test-requirements.txt` (from PyPI; again only when that file changes), builds the
//! package's wheel with `maturin build --release --strip` (into this same target directory, so
//! it reuses what `cargo test --release` compiled; the wheel goes to `target/wheels`), installs
//! that wheel into the environment, as a user installs it, checks from outside the source tree
//! that Python imports the installed copy, and runs pytest. pytest's summary line is kept in
//! `target/pytest-summary.txt` for `.ci/run`'s count.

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
    let wheels = target.join("wheels");
    let _ = std::fs::remove_dir_all(&wheels);
    run(
        Command::new(bin.join("maturin"))
            .args(["build", "--release", "--strip", "--quiet", "--out"])
            .arg(&wheels)
            .current_dir(root.join("python"))
            .env("VIRTUAL_ENV", python.parent().unwrap().parent().unwrap())
            .env("PATH", &path)
            .env("CARGO_TARGET_DIR", &target),
        "building the wheel (maturin build --release)",
    );
    let wheel = std::fs::read_dir(&wheels)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|e| e == "whl"))
        .expect("maturin wrote a wheel");
    let name = wheel.file_name().unwrap().to_string_lossy().into_owned();
    assert!(name.contains("-cp39-abi3-"), "one abi3 wheel for every CPython from 3.9: {name}");
    run(
        Command::new(&python)
            .args(["-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--no-deps", "--force-reinstall"])
            .arg(&wheel),
        "installing the wheel",
    );
    // From a directory outside the source tree, Python finds the wheel's copy, native module
    // and all.
    let elsewhere = target.join("wheel-import-check");
    std::fs::create_dir_all(&elsewhere).unwrap();
    let imported = run(
        Command::new(&python)
            .args([
                "-c",
                "import gradient_nbv, gradient_nbv._native as n; print(gradient_nbv.__file__); print(n.__file__)",
            ])
            .current_dir(&elsewhere),
        "importing the installed wheel",
    );
    let site = python.parent().unwrap().parent().unwrap().canonicalize().unwrap();
    for file in imported.lines().filter(|l| !l.trim().is_empty()) {
        let file = PathBuf::from(file.trim()).canonicalize().unwrap();
        assert!(
            file.starts_with(&site) && file.to_string_lossy().contains("site-packages"),
            "{} is not the installed wheel's",
            file.display()
        );
    }
    // pytest's own script, not `python -m pytest`, which would put the current directory (and
    // with it the package's source, `python/gradient_nbv`) before the installed wheel.
    let out = Command::new(bin.join("pytest"))
        .args(["-q", "-p", "no:cacheprovider", "tests"])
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
