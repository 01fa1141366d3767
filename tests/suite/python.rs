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
//!
//! It also checks that the wheel's build leaves the README's other command, `cargo run
//! --release`, nothing to compile.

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

/// Whether cargo sets the environment variable `name` for the test process it runs (the
/// package's manifest, name and version, the binaries' paths).
fn set_by_cargo_for_tests(name: &str) -> bool {
    matches!(
        name,
        "CARGO_MANIFEST_DIR"
            | "CARGO_MANIFEST_PATH"
            | "CARGO_CRATE_NAME"
            | "CARGO_PRIMARY_PACKAGE"
            | "CARGO_TARGET_TMPDIR"
    ) || name.starts_with("CARGO_PKG_")
        || name.starts_with("CARGO_BIN_")
}

/// `cmd` without the variables cargo set for this test, as a user's shell would run it.
///
/// Why: ring's build script watches `CARGO_MANIFEST_DIR` and the `CARGO_PKG_*` variables
/// (`cargo:rerun-if-env-changed`). A wheel built with this test's values rewrites ring's
/// fingerprint in the shared target directory, and `cargo run --release` from a shell, where they
/// are unset, then rebuilt ring and the six crates over it (22 s on 2 cores).
fn as_a_shell_runs(cmd: &mut Command) -> &mut Command {
    for (name, _) in std::env::vars_os() {
        let name = name.to_string_lossy();
        if set_by_cargo_for_tests(&name) {
            cmd.env_remove(&*name);
        }
    }
    cmd
}

/// The packages that `cargo build --release --bins`, run as from a shell, compiles in `target`
/// (none, when the test build and the wheel's left everything fresh).
fn compiled_by_cargo_build(root: &Path, target: &Path) -> Vec<String> {
    let text = run(
        as_a_shell_runs(
            Command::new(env!("CARGO"))
                .args(["build", "--release", "--bins", "--message-format=json"])
                .current_dir(root)
                .env("CARGO_TARGET_DIR", target),
        ),
        "cargo build --release --bins",
    );
    text.lines()
        .filter(|l| l.contains(r#""reason":"compiler-artifact""#) && l.contains(r#""fresh":false"#))
        .filter_map(|l| l.split(r#""package_id":""#).nth(1)?.split('"').next().map(str::to_string))
        .collect()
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
        as_a_shell_runs(
            Command::new(bin.join("maturin"))
                .args(["build", "--release", "--strip", "--quiet", "--out"])
                .arg(&wheels)
                .current_dir(root.join("python"))
                .env("VIRTUAL_ENV", python.parent().unwrap().parent().unwrap())
                .env("PATH", &path)
                .env("CARGO_TARGET_DIR", &target),
        ),
        "building the wheel (maturin build --release)",
    );
    // The README's two commands share one build: after the test command (this wheel included),
    // `cargo run --release` finds everything compiled.
    let compiled = compiled_by_cargo_build(&root, &target);
    assert!(
        compiled.is_empty(),
        "after `cargo test --release` and the wheel's build, `cargo build --release --bins` compiled \
         again:\n{}",
        compiled.join("\n")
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
