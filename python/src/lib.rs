//! `fidvr._native`: the Rust side of the `fidvr` Python package.
//!
//! Thin bindings over `sim_core::env` (the FIDVR environment and its baseline policies) and
//! `es_core` (trained policies). Every input from Python is validated here before it reaches
//! the library, so nothing that Python can pass makes the library panic: wrong shapes,
//! non-finite actions, unknown scenarios, missing or malformed files and calls out of order
//! are Python exceptions (`ValueError`, `FileNotFoundError`, `RuntimeError`) with the messages
//! of the `fidvr` command line where it has one. The pure-Python package (`fidvr/`) adds the
//! gymnasium classes on top.

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyValueError};
use pyo3::prelude::*;
use sim_core::env::{EnvConfig, EnvInfo, FidvrEnv};
use sim_core::scenario::{FaultScenario, OperatingPoint, ScenarioSet};

mod env;
mod policy;
mod pool;

/// What a policy needs to know of the environment it acts in.
#[derive(Debug)]
pub(crate) struct EnvShared {
    pub info: EnvInfo,
    pub config: EnvConfig,
}

/// A `ValueError`.
pub(crate) fn value_error(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// An I/O error on `path` as the right Python exception (`FileNotFoundError` when the file
/// is missing), with the CLI's message.
pub(crate) fn io_error(msg: String, e: &std::io::Error) -> PyErr {
    match e.kind() {
        std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(msg),
        _ => PyOSError::new_err(msg),
    }
}

/// The config by built-in name or TOML path (the CLI's `--env-config`).
pub(crate) fn load_config(name: &str) -> PyResult<EnvConfig> {
    if sim_core::env::config::BUILTIN_CONFIGS.contains(&name) {
        return EnvConfig::builtin(name).map_err(|e| value_error(e.to_string()));
    }
    let path = Path::new(name);
    if !path.exists() {
        return Err(value_error(format!(
            "no environment config {name:?}: built in are rlgc and paper, or give a .toml file"
        )));
    }
    let text = std::fs::read_to_string(path)
        .map_err(|e| io_error(format!("cannot read {}: {e}", path.display()), &e))?;
    EnvConfig::from_toml(&text, &path.display().to_string()).map_err(|e| value_error(e.to_string()))
}

/// Applies `case` / `dyr` to a config as `--case` / `--dyr` do: the RAW becomes the base
/// operating point (pf1, and the others scaled from it).
pub(crate) fn with_case(
    mut config: EnvConfig,
    case: Option<PathBuf>,
    dyr: Option<PathBuf>,
) -> PyResult<EnvConfig> {
    for p in case.iter().chain(dyr.iter()) {
        if !p.is_file() {
            return Err(PyFileNotFoundError::new_err(format!(
                "no such file: {}",
                p.display()
            )));
        }
    }
    // A file given here replaces whatever case the config carried, text included.
    if let Some(c) = case {
        config.raw = Some(c);
        config.raw_text = None;
    }
    if let Some(d) = dyr {
        config.dyr = Some(d);
        config.dyr_text = None;
    }
    Ok(config)
}

/// Builds an environment (a `ValueError` naming what is wrong with the case or config).
pub(crate) fn build_env(config: &EnvConfig) -> PyResult<FidvrEnv> {
    FidvrEnv::new(config).map_err(|e| value_error(e.to_string()))
}

/// One scenario by id, with the CLI's messages for what is not one.
pub(crate) fn scenario_by_id(id: &str) -> PyResult<FaultScenario> {
    if OperatingPoint::by_name(id).is_some() {
        return Err(value_error(format!(
            "{id} is an operating point: give a fault scenario (`fidvr scenarios --set train|test`), or {id}/no-fault to run it without one"
        )));
    }
    FaultScenario::by_id(id).ok_or_else(|| {
        value_error(format!(
            "unknown scenario set or id {id:?}; expected train, test or an id (`fidvr scenarios --set train|test` lists them)"
        ))
    })
}

/// Refuses a scenario whose fault bus the environment's case lacks (the CLI's check).
pub(crate) fn check_fault_bus(env: &FidvrEnv, scenario: &FaultScenario) -> PyResult<()> {
    let Some(bus) = scenario.fault_bus else {
        return Ok(());
    };
    if env.simulator().network().bus_index(bus).is_some() {
        return Ok(());
    }
    Err(value_error(format!(
        "the case {} has no bus {:?} where the scenarios put their faults",
        env.config()
            .raw
            .as_ref()
            .map_or("(embedded IEEE 300-bus)".into(), |p| p
                .display()
                .to_string()),
        [bus]
    )))
}

/// The environment of the default config (`rlgc`, embedded case), built once: what a policy
/// loaded without an environment is checked against.
pub(crate) fn default_shared() -> PyResult<Arc<EnvShared>> {
    static DEFAULT: OnceLock<Result<Arc<EnvShared>, String>> = OnceLock::new();
    DEFAULT
        .get_or_init(|| {
            let config = EnvConfig::builtin("rlgc").map_err(|e| e.to_string())?;
            let env = FidvrEnv::new(&config).map_err(|e| e.to_string())?;
            Ok(Arc::new(EnvShared {
                info: env.info().clone(),
                config,
            }))
        })
        .clone()
        .map_err(value_error)
}

/// The ids of a scenario set (`train`: 36, `test`: 136), in the CLI's order.
#[pyfunction]
fn scenario_ids(set: &str) -> PyResult<Vec<String>> {
    let set = ScenarioSet::from_name(set).ok_or_else(|| {
        value_error(format!(
            "unknown scenario set {set:?}; expected train or test"
        ))
    })?;
    Ok(set.scenarios().into_iter().map(|s| s.id).collect())
}

/// A scenario's description: `(id, operating_point, fault_bus or None, fault_start_s,
/// fault_duration_s)`.
#[pyfunction]
fn scenario_info(id: &str) -> PyResult<(String, String, Option<u32>, f64, f64)> {
    let s = scenario_by_id(id)?;
    Ok((
        s.id,
        s.operating_point,
        s.fault_bus,
        s.fault_start_s,
        s.fault_duration_s,
    ))
}

/// The built-in environment configs.
#[pyfunction]
fn builtin_configs() -> Vec<&'static str> {
    sim_core::env::config::BUILTIN_CONFIGS.to_vec()
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(scenario_ids, m)?)?;
    m.add_function(wrap_pyfunction!(scenario_info, m)?)?;
    m.add_function(wrap_pyfunction!(builtin_configs, m)?)?;
    m.add_class::<env::EnvCore>()?;
    m.add_class::<env::VecEnvCore>()?;
    m.add_class::<policy::BaselineCore>()?;
    m.add_class::<policy::LearnedCore>()?;
    Ok(())
}
