//! The job spec: what `fidvr train --config` reads and `fidvr submit` sends. It is the training
//! config's TOML with two more keys, so one file serves both:
//!
//! ```toml
//! environment = "rlgc"      # a built-in environment config, or a [environment] table
//! scenarios = "train"       # the training scenario set
//! method = "guided-meta-es-tam"
//! iterations = 30
//! # ... the rest of the training config (es_core::train::TrainConfig)
//! ```
//!
//! A spec on the wire is self-contained: [`JobSpec::to_toml`] writes the environment config
//! inline, so coordinator and workers build the same environment from the text alone (case
//! files named in it are read by each process from its own working directory, and compared by
//! digest).

use es_core::train::TrainConfig;
use sim_core::env::EnvConfig;
use sim_core::scenario::{FaultScenario, ScenarioSet};

/// Turns an `environment` string that is not a built-in name into a config (the CLI reads it
/// as a file).
pub type ResolveFile<'a> = dyn Fn(&str) -> Result<EnvConfig, String> + 'a;

/// A complete, validated job.
#[derive(Debug, Clone, PartialEq)]
pub struct JobSpec {
    /// Training method and hyper-parameters, seed, iterations, checkpoint interval.
    pub train: TrainConfig,
    /// The environment.
    pub env: EnvConfig,
    /// The training scenarios.
    pub scenarios: ScenarioSet,
}

/// A spec that cannot be used, by field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("job spec field `{field}`: {message}")]
pub struct SpecError {
    /// The field (dotted path).
    pub field: String,
    /// What was expected.
    pub message: String,
}

fn spec_error(field: impl Into<String>, message: impl Into<String>) -> SpecError {
    SpecError {
        field: field.into(),
        message: message.into(),
    }
}

impl JobSpec {
    /// Parses and validates a spec. `environment` may be a built-in name or an inline table;
    /// `resolve_file` turns any other string into a config (the CLI reads it as a path; the
    /// coordinator accepts only self-contained specs and passes `None`).
    ///
    /// # Errors
    /// Bad TOML (with line and column) or the first field out of range.
    pub fn from_toml(
        text: &str,
        resolve_file: Option<&ResolveFile<'_>>,
    ) -> Result<JobSpec, SpecError> {
        if text.len() > crate::MAX_SPEC_BYTES {
            return Err(spec_error(
                "(spec)",
                format!("{} bytes, at most {}", text.len(), crate::MAX_SPEC_BYTES),
            ));
        }
        // One parse of the whole text, so errors carry the file's own lines.
        let mut train = TrainConfig::from_toml(text).map_err(|e| SpecError {
            field: e.field,
            message: e.message,
        })?;
        let env = match train.environment.take() {
            None => {
                EnvConfig::builtin("rlgc").map_err(|e| spec_error("environment", e.to_string()))?
            }
            Some(toml::Value::String(name)) => match EnvConfig::builtin(&name) {
                Ok(c) => c,
                Err(_) => match resolve_file {
                    Some(resolve) => resolve(&name).map_err(|e| spec_error("environment", e))?,
                    None => {
                        return Err(spec_error(
                            "environment",
                            format!(
                                "'{name}' is not a built-in config (rlgc, paper); a submitted spec \
                                 carries any other config inline as an [environment] table"
                            ),
                        ))
                    }
                },
            },
            Some(toml::Value::Table(t)) => {
                let c: EnvConfig =
                    toml::Value::Table(t)
                        .try_into()
                        .map_err(|e: toml::de::Error| {
                            spec_error("environment", e.message().to_string())
                        })?;
                c.validate()
                    .map_err(|e| spec_error("environment", e.to_string()))?;
                c
            }
            Some(other) => {
                return Err(spec_error(
                    "environment",
                    format!("a config name or table, not a {}", other.type_str()),
                ))
            }
        };
        let scenarios = match train.scenarios.take() {
            None => ScenarioSet::Train,
            Some(name) => ScenarioSet::from_name(&name)
                .ok_or_else(|| spec_error("scenarios", format!("'{name}': train or test")))?,
        };
        Ok(JobSpec {
            train,
            env,
            scenarios,
        })
    }

    /// Checks every value again (after overrides).
    ///
    /// # Errors
    /// The first field out of range.
    pub fn validate(&self) -> Result<(), SpecError> {
        self.train.validate().map_err(|e| SpecError {
            field: e.field,
            message: e.message,
        })?;
        self.env
            .validate()
            .map_err(|e| spec_error("environment", e.to_string()))
    }

    /// The self-contained TOML of the spec (environment inline). Parsing it gives the same spec.
    pub fn to_toml(&self) -> String {
        let mut train = self.train.clone();
        train.scenarios = Some(self.scenarios.name().into());
        train.environment =
            Some(toml::Value::try_from(&self.env).expect("an environment config is a table"));
        toml::to_string(&train).expect("a training config serializes")
    }

    /// The training scenarios, in task index order.
    pub fn scenario_list(&self) -> Vec<FaultScenario> {
        self.scenarios.scenarios()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SPEC: &str = r#"
method = "ars"
iterations = 3
scenarios_per_direction = 2
[optimizer]
directions = 4
top_directions = 2
seed = 5
"#;

    #[test]
    fn a_spec_round_trips_through_its_self_contained_toml() {
        let spec = JobSpec::from_toml(SPEC, None).unwrap();
        assert_eq!(spec.env, EnvConfig::builtin("rlgc").unwrap());
        assert_eq!(spec.scenarios, ScenarioSet::Train);
        let text = spec.to_toml();
        assert!(text.contains("[environment]"), "{text}");
        assert_eq!(JobSpec::from_toml(&text, None).unwrap(), spec);
    }

    #[test]
    fn bad_fields_are_named() {
        let cases = [
            ("iterations = 0\n", "iterations"),
            ("scenarios = \"nope\"\n", "scenarios"),
            ("environment = \"elsewhere.toml\"\n", "environment"),
            ("environment = 3\n", "environment"),
            ("bogus = 1\n", "(file)"),
        ];
        for (extra, field) in cases {
            let text = if extra.starts_with("iterations") {
                SPEC.replace("iterations = 3\n", extra)
            } else {
                format!("{extra}{SPEC}")
            };
            let e = JobSpec::from_toml(&text, None).unwrap_err();
            assert_eq!(e.field, field, "{extra}: {e}");
        }
        let e = JobSpec::from_toml("method = [", None).unwrap_err();
        assert_eq!(e.field, "(file)");
        assert!(e.message.contains("line 1"), "{}", e.message);
    }
}
