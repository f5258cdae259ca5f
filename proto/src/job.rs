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
//! inline, and a client carries the text of every case file it names inline too
//! (`environment.raw_text`, `environment.dyr_text`; see [`JobSpec::inline_case_files`]), so
//! coordinator and workers build the same environment from the text alone and never open a
//! path a client wrote. A coordinator started with `--data-dir` may instead read a relative
//! path under that directory and inline its text before any worker sees the spec.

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

    /// Makes the spec self-contained: the text of every case file its environment names is read
    /// with `read(field, path)` (`field`: `environment.raw` or `environment.dyr`) and carried
    /// inline. A client does this with its own files before submitting.
    ///
    /// # Errors
    /// The first error of `read`, or an inline text over [`sim_core::env::MAX_CASE_TEXT_BYTES`].
    pub fn inline_case_files(
        &mut self,
        mut read: impl FnMut(&'static str, &std::path::Path) -> Result<String, String>,
    ) -> Result<(), SpecError> {
        let mut failed = None;
        self.env
            .inline_case_files(|field, path| {
                let field = if field == "raw" {
                    "environment.raw"
                } else {
                    "environment.dyr"
                };
                read(field, path).inspect_err(|_| failed = Some(field))
            })
            .map_err(|e| spec_error(failed.unwrap_or("environment"), e))?;
        self.env
            .validate()
            .map_err(|e| spec_error("environment", e.to_string()))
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
    fn inline_case_texts_round_trip_byte_for_byte() {
        let mut spec = JobSpec::from_toml(SPEC, None).unwrap();
        spec.env.raw = Some("cases/a.raw".into());
        spec.env.dyr = Some("cases/a.dyr".into());
        // What TOML could normalize or choke on: CRLF and lone CR, tabs, both quote kinds and
        // their triples, backslashes, control characters, a byte-order mark, non-ASCII.
        let raw = "\u{feff}0, 100.0 / 'PSS/E'\r\n\"\"\"x\"\"\" ''' \\n\t\u{1}\r\nend\rÅ\n";
        let dyr = "1 'GENCLS' 1 5.0 0.0 /\n\n\n";
        let mut read = Vec::new();
        spec.inline_case_files(|field, path| {
            read.push((field, path.to_path_buf()));
            Ok(if field == "environment.raw" { raw } else { dyr }.to_string())
        })
        .unwrap();
        assert_eq!(
            read,
            vec![
                ("environment.raw", "cases/a.raw".into()),
                ("environment.dyr", "cases/a.dyr".into())
            ]
        );
        let back = JobSpec::from_toml(&spec.to_toml(), None).unwrap();
        assert_eq!(back.env.raw_text.as_deref(), Some(raw));
        assert_eq!(back.env.dyr_text.as_deref(), Some(dyr));
        assert_eq!(back, spec);
        // A config carrying its texts reads nothing more.
        spec.inline_case_files(|_, _| panic!("read again")).unwrap();
        // The shipped case and its largest DYR fit one spec with room to spare.
        let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let mut big = JobSpec::from_toml(SPEC, None).unwrap();
        big.env.raw = Some(root.join("data/ieee300/IEEE300Bus_modified_noHVDC_v2.raw"));
        big.env.dyr = Some(root.join("data/ieee300/IEEE300_dyn_cmld_allzones.dyr"));
        big.inline_case_files(|_, p| std::fs::read_to_string(p).map_err(|e| e.to_string()))
            .unwrap();
        let text = big.to_toml();
        assert!(text.len() < crate::MAX_SPEC_BYTES / 4, "{}", text.len());
        assert_eq!(JobSpec::from_toml(&text, None).unwrap(), big);
    }

    #[test]
    fn a_case_file_that_cannot_be_read_is_named_by_field() {
        let mut spec = JobSpec::from_toml(SPEC, None).unwrap();
        spec.env.dyr = Some("missing.dyr".into());
        let e = spec
            .inline_case_files(|_, _| Err("no such file".into()))
            .unwrap_err();
        assert_eq!(e.field, "environment.dyr");
        spec.env.dyr_text = Some("x".repeat(sim_core::env::MAX_CASE_TEXT_BYTES + 1));
        let e = spec.inline_case_files(|_, _| unreachable!()).unwrap_err();
        assert_eq!(e.field, "environment", "{e}");
        assert!(e.message.contains("dyr_text"), "{e}");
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
