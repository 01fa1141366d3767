//! Which planner a trial runs, as the trial configuration writes it.
//!
//! A trial file writes the planner as its name, `"planner": "sampling"`, or as a one-key map
//! from the name to its parameters, `"planner": {"gradient": {"max_step_m": 0.1}}`. This crate
//! knows no planner: a [`PlannerSpec`] keeps the name and the parameters as written, and the
//! app's planner registry (`nbv_sim::registry`) reads them into the planner's own typed
//! parameters at load, rejecting an unknown planner or field and naming the field's path
//! (`planner.gradient.optimizer.step_size: must be a positive finite number, got NaN`).

use std::fmt;

use serde::de::{self, MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// A planner's name and its parameters as written in a trial file.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannerSpec {
    /// The planner's registered name (`gradient`, `sampling`, …).
    pub name: String,
    /// Its parameters as JSON; `Null` takes the planner's defaults (and is how a planner
    /// without parameters is written). A registry's resolved spec holds every field.
    pub params: serde_json::Value,
}

impl PlannerSpec {
    /// The planner called `name`, with its defaults.
    pub fn named(name: impl Into<String>) -> Self {
        Self { name: name.into(), params: serde_json::Value::Null }
    }

    /// The planner called `name` with `params` as written.
    pub fn with_params(name: impl Into<String>, params: serde_json::Value) -> Self {
        Self { name: name.into(), params }
    }
}

impl Serialize for PlannerSpec {
    /// A bare name without parameters, else the one-key map `{name: params}`.
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        if self.params.is_null() {
            serializer.serialize_str(&self.name)
        } else {
            let mut map = serializer.serialize_map(Some(1))?;
            map.serialize_entry(&self.name, &self.params)?;
            map.end()
        }
    }
}

impl<'de> Deserialize<'de> for PlannerSpec {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct SpecVisitor;

        impl<'de> Visitor<'de> for SpecVisitor {
            type Value = PlannerSpec;

            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a planner name or a one-key map from it to its parameters")
            }

            fn visit_str<E: de::Error>(self, name: &str) -> Result<PlannerSpec, E> {
                Ok(PlannerSpec::named(name))
            }

            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<PlannerSpec, A::Error> {
                let Some(name) = map.next_key::<String>()? else {
                    return Err(de::Error::custom("a planner map needs one key, the planner's name"));
                };
                let params: serde_json::Value = map.next_value()?;
                if let Some(extra) = map.next_key::<String>()? {
                    return Err(de::Error::custom(format!("a planner map has one key; {extra:?} is a second")));
                }
                Ok(PlannerSpec { name, params })
            }
        }

        deserializer.deserialize_any(SpecVisitor)
    }
}

/// Rewrites a trial configuration (JSON) written before the planner carried its parameters,
/// `"planner": "gradient", "planner_params": {…}`, into today's `"planner": {"gradient": {…}}`
/// (a bare name when there were no parameters), so older results files and `--config` files
/// still read and replay. Returns whether anything changed; today's form is left alone. A
/// planner's own older parameter maps are upgraded by the planner (`nbv_sim::registry`).
pub fn upgrade_legacy_planner(config: &mut serde_json::Value) -> bool {
    let Some(map) = config.as_object_mut() else { return false };
    let (Some(serde_json::Value::String(name)), true) =
        (map.get("planner").cloned(), map.contains_key("planner_params"))
    else {
        return false;
    };
    let params = map.remove("planner_params").unwrap_or(serde_json::Value::Null);
    let planner = if params.is_null() { serde_json::Value::String(name) } else { serde_json::json!({ name: params }) };
    map.insert("planner".into(), planner);
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn read(json: &str) -> Result<PlannerSpec, String> {
        serde_json::from_str(json).map_err(|e| e.to_string())
    }

    #[test]
    fn a_name_or_a_one_key_map_round_trips() {
        assert_eq!(read(r#""sampling""#).unwrap(), PlannerSpec::named("sampling"));
        let map = read(r#"{"gradient": {"max_step_m": 0.1}}"#).unwrap();
        assert_eq!(map, PlannerSpec::with_params("gradient", serde_json::json!({"max_step_m": 0.1})));
        for spec in [map, PlannerSpec::named("random")] {
            assert_eq!(read(&serde_json::to_string(&spec).unwrap()).unwrap(), spec, "round trip");
        }
        assert_eq!(serde_json::to_string(&PlannerSpec::named("random")).unwrap(), r#""random""#);
        assert!(read(r#"{"gradient": {}, "random": {}}"#).unwrap_err().contains("second"));
        assert!(read(r#"{}"#).unwrap_err().contains("needs one key"));
        assert!(read("3").is_err());
    }

    #[test]
    fn legacy_planner_fields_are_upgraded() {
        let mut old = serde_json::json!({"views": 5, "planner": "gradient", "planner_params": {"max_step_m": 0.1}});
        assert!(upgrade_legacy_planner(&mut old));
        assert_eq!(old, serde_json::json!({"views": 5, "planner": {"gradient": {"max_step_m": 0.1}}}));
        let mut bare = serde_json::json!({"planner": "sampling", "planner_params": null});
        assert!(upgrade_legacy_planner(&mut bare));
        assert_eq!(bare, serde_json::json!({"planner": "sampling"}));
        let mut today = serde_json::json!({"planner": {"gradient": {}}, "planner_params": 1});
        assert!(!upgrade_legacy_planner(&mut today), "today's form, even with a stray key, is left to the parser");
    }
}
