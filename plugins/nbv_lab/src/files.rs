//! The files commands read and write: trial configurations (a bare configuration, a metrics
//! file or a results line) and output paths checked before a long run.

use anyhow::{Context, Result};

use nbv_sim::config::TrialConfig;

use crate::error::invalid_input;
use crate::planners::PlannerRegistry;

/// Reads a trial configuration from a metrics file, a results line or a bare configuration,
/// its planner's parameters read by that planner of `registry`.
pub fn load_config(registry: &PlannerRegistry, path: &std::path::Path) -> crate::Result<TrialConfig> {
    read_config(registry, path).map_err(Into::into)
}

/// [`load_config`], inside the app.
pub fn read_config(registry: &PlannerRegistry, path: &std::path::Path) -> Result<TrialConfig> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    // A whole JSON document, or else the first line of a JSON-lines results file.
    let document = if serde_json::from_str::<serde::de::IgnoredAny>(&text).is_ok() {
        text.as_str()
    } else {
        text.lines().next().unwrap_or("")
    };
    let value: serde_json::Value =
        serde_json::from_str(document).with_context(|| format!("{} is not JSON", path.display()))?;
    let wrapper = ["trial", "config"].into_iter().find(|k| value.get(k).is_some_and(|v| v.is_object()));
    let mut inner = wrapper.map_or_else(|| value.clone(), |k| value[k].clone());
    // The configuration is read from its text, not from the parsed value, so that its objects
    // keep the file's key order: a scene's `kind` comes first, and an error inside the scene
    // then names its field (`scene.base_m`). A legacy planner is rewritten in the value first.
    let read = if nbv_sim::planner_spec::upgrade_legacy_planner(&mut inner) {
        serde_path_to_error::deserialize(inner)
    } else {
        let raw = match wrapper {
            Some(key) => {
                let parts: std::collections::HashMap<String, &serde_json::value::RawValue> =
                    serde_json::from_str(document).with_context(|| format!("{} is not JSON", path.display()))?;
                parts[key].get()
            }
            None => document,
        };
        serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_str(raw))
    };
    // The error names the field's path, e.g. `robot.speed_fraction` or `viewz` (unknown field).
    let mut config: TrialConfig = read.map_err(|e| {
        let at = e.path().to_string();
        let at = if at == "." { String::new() } else { format!(" at {at}") };
        invalid_input(format!("{} is not a valid trial configuration{at}: {}", path.display(), e.inner()))
    })?;
    // The planner's parameters are read by the planner itself, named the same way.
    let planner = registry.resolve(&config.planner).map_err(|e| {
        invalid_input(format!("{} is not a valid trial configuration at {}: {}", path.display(), e.field, e.problem))
    })?;
    config.planner = planner.spec();
    Ok(config)
}

/// Fails early when a file cannot be created (so a long run does not end in a write error).
pub fn check_writable(path: &std::path::Path) -> Result<()> {
    if path.is_dir() {
        return Err(invalid_input(format!("cannot write {}: it is a directory", path.display())));
    }
    let existed = path.exists();
    std::fs::OpenOptions::new()
        .append(true)
        .create(true)
        .open(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    if !existed {
        let _ = std::fs::remove_file(path);
    }
    Ok(())
}
