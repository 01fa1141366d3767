//! The Python test (`tests/suite/python.rs`) builds the native module with `maturin build --release`
//! into the target directory that `cargo test --release` has just filled, and the README's other
//! command, `cargo run --release`, builds the app there without dev-dependencies. Cargo reuses a
//! dependency only when its feature set is the same in both builds; one differing feature low in
//! the graph (num-complex's `default`, say) rebuilds everything above it, which cost CI 3½
//! minutes. This test fails when a crate present in both builds gets different features.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::process::Command;

/// `package version → its feature sets` for one `cargo tree` resolution (a package built for
/// the host, as a build script's or a proc macro's dependency, and for the target has two).
fn resolution(args: &[&str]) -> BTreeMap<String, BTreeSet<String>> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let out = Command::new(env!("CARGO"))
        .args(["tree", "--offline", "--prefix", "none", "-f", "{p}|{f}"])
        .args(args)
        .current_dir(&root)
        .output()
        .expect("cannot start cargo tree");
    assert!(out.status.success(), "cargo tree {args:?} failed:\n{}", String::from_utf8_lossy(&out.stderr));
    let mut sets: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for line in String::from_utf8(out.stdout).expect("cargo tree prints UTF-8").lines() {
        let line = line.trim_end_matches(" (*)");
        let Some((package, features)) = line.split_once('|') else { continue };
        // Path packages print their directory, which differs between clones but not builds.
        let package = package.split(" (/").next().unwrap_or(package).trim().to_string();
        sets.entry(package).or_default().insert(features.trim().to_string());
    }
    sets
}

/// The packages of `other` (a build called `name`) that the test build has with other features.
fn differences(
    tests: &BTreeMap<String, BTreeSet<String>>,
    other: &BTreeMap<String, BTreeSet<String>>,
    name: &str,
) -> Vec<String> {
    other
        .iter()
        .filter_map(|(package, features)| {
            let theirs = tests.get(package)?;
            (theirs != features).then(|| format!("{package}: tests {theirs:?}, {name} {features:?}"))
        })
        .collect()
}

#[test]
fn the_native_module_build_reuses_every_crate_the_test_build_made() {
    // What `cargo test --release` builds: the default members with their dev-dependencies.
    let tests = resolution(&["-e", "normal,dev,build"]);
    // What maturin builds (python/pyproject.toml): the module with its features, no dev-deps.
    let module = resolution(&["-p", "nbv_py", "-e", "normal,build", "--features", "pyo3/extension-module"]);
    let differing = differences(&tests, &module, "module");
    assert!(
        differing.is_empty(),
        "these crates are built twice, once per feature set (align them in Cargo.toml's \
         dev-dependencies):\n{}",
        differing.join("\n")
    );
    // The README's other command, `cargo run --release`: the app without dev-dependencies. A
    // difference here rebuilt 67 crates (3 min on 2 cores) after the test command.
    let bins = resolution(&["-e", "normal,build"]);
    let differing = differences(&tests, &bins, "cargo build");
    assert!(
        differing.is_empty(),
        "`cargo run --release` after `cargo test --release` builds these crates again (give the app the \
         features as normal dependencies):\n{}",
        differing.join("\n")
    );
    // The module's build must not lose the crates the comparison is about.
    assert!(module.keys().any(|p| p.starts_with("nbv_core ")), "nbv_core is missing from nbv_py's tree");
}
