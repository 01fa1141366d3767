//! Bad input ends in one `error:` line that states each cause once, and a non-zero exit.
//!
//! The end-to-end tests' own bad-input cases go through `common::errors_of`, which checks every
//! `error:` line the same way; these are the cases where a cause used to be printed twice.

use crate::common;

use common::{errors_of, scratch_dir};

/// `args` fail with exit code 1 and one `error:` line that contains `needle` (and, checked by
/// `errors_of`, says each of its causes once).
fn fails_once(args: &[&str], needle: &str) {
    let (code, errors) = errors_of(args);
    assert_eq!(code, Some(1), "{args:?}: {errors:?}");
    assert_eq!(errors.len(), 1, "{args:?}: {errors:?}");
    assert!(errors[0].contains(needle), "{args:?}: {:?} does not say {needle:?}", errors[0]);
}

#[test]
fn a_missing_file_an_unwritable_path_and_a_bad_scan_field_each_say_their_cause_once() {
    let dir = scratch_dir("errors-once");
    let missing = dir.join("missing.glb");
    fails_once(&["run", "--plant-mesh", missing.to_str().unwrap(), "--no-record"], "No such file or directory");
    fails_once(&["plant", "export", "--out", "/nonexistent/x.glb"], "No such file or directory");
    fails_once(&["scan", "--region-height-m", "1.5,0.5", "--no-record"], "scan.region_height_m");
    // Both kinds of batch check their jobs in one place, before anything runs.
    let out = dir.join("never.jsonl");
    for which in ["nodes", "plants"] {
        fails_once(
            &["experiment", which, "--quick", "--jobs", "0", "--out", out.to_str().unwrap()],
            "--jobs must be at least 1",
        );
    }
    assert!(!out.exists(), "nothing written for a batch that never started");
}

#[test]
fn the_repeat_check_catches_a_doubled_cause() {
    let doubled = "error: cannot export the plant: /x.glb: No such file or directory (os error 2): No such file or directory (os error 2)";
    assert!(std::panic::catch_unwind(|| common::assert_each_cause_once(doubled)).is_err());
    common::assert_each_cause_once("error: cannot export the plant: /x.glb: No such file or directory (os error 2)");
}
