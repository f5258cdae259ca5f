//! The environment bindings: `EnvCore` (one `FidvrEnv`) and `VecEnvCore` (N of them, stepped
//! on Rust threads in one call). Both release the GIL while they simulate.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use numpy::ndarray::Array2;
use numpy::PyUntypedArrayMethods;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArrayDyn};
use pyo3::exceptions::PyRuntimeError;
use pyo3::intern;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyString};
use pyo3::IntoPyObjectExt;
use sim_core::env::{EnvInfo, Environment, EpisodeEnd, FidvrEnv};
use sim_core::scenario::FaultScenario;

use crate::pool::{lock, Job, Pool, Slot};
use crate::{
    build_env, check_fault_bus, load_config, scenario_by_id, value_error, with_case, EnvShared,
};

/// Python's notation for a shape: `(46,)`, `(2, 46)`.
pub(crate) fn shape_str(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// `obj` as a float64 array: itself when it is one, else `numpy.asarray(obj, float64)`.
pub(crate) fn as_f64_array<'py>(obj: &Bound<'py, PyAny>) -> PyResult<PyReadonlyArrayDyn<'py, f64>> {
    if let Ok(a) = obj.extract::<PyReadonlyArrayDyn<'py, f64>>() {
        return Ok(a);
    }
    let py = obj.py();
    let converted = py
        .import(intern!(py, "numpy"))?
        .call_method1(intern!(py, "asarray"), (obj, intern!(py, "float64")))?;
    converted
        .extract::<PyReadonlyArrayDyn<'py, f64>>()
        .map_err(Into::into)
}

/// Copies a vector of `n` floats from `obj` into `out`; `what` names it in the messages
/// (`action`, `observation`).
pub(crate) fn read_vector(
    obj: &Bound<'_, PyAny>,
    out: &mut [f64],
    what: &str,
    hint: &str,
) -> PyResult<()> {
    // The fast path: a contiguous 1-D float64 array, the common case.
    if let Ok(a) = obj.extract::<PyReadonlyArray1<'_, f64>>() {
        if let Ok(s) = a.as_slice() {
            if s.len() == out.len() {
                out.copy_from_slice(s);
                return Ok(());
            }
        }
    }
    let a = as_f64_array(obj)?;
    if a.shape() != [out.len()] {
        return Err(value_error(format!(
            "{what} has shape {}; this environment takes {}: {hint}",
            shape_str(a.shape()),
            shape_str(&[out.len()])
        )));
    }
    for (o, v) in out.iter_mut().zip(a.as_array().iter()) {
        *o = *v;
    }
    Ok(())
}

fn non_finite_name(v: f64) -> &'static str {
    if v.is_nan() {
        "NaN"
    } else if v > 0.0 {
        "inf"
    } else {
        "-inf"
    }
}

/// Refuses a non-finite action, naming its position and bus.
pub(crate) fn check_finite_action(action: &[f64], info: &EnvInfo, prefix: &str) -> PyResult<()> {
    if let Some(j) = action.iter().position(|a| !a.is_finite()) {
        return Err(value_error(format!(
            "{prefix}action[{j}] (action bus {}) is {}: every action must be a finite number in [-1, 1] (-1 sheds {} % of the bus's initial load this step, +1 nothing)",
            info.action_buses[j],
            non_finite_name(action[j]),
            info.max_shed_fraction * 100.0
        )));
    }
    Ok(())
}

pub(crate) fn action_hint(info: &EnvInfo) -> String {
    format!(
        "one value in [-1, 1] per action bus ({} of them, `action_buses`)",
        info.action_size
    )
}

/// A value as a Python object (for numpy object arrays).
fn object<'py, T: IntoPyObject<'py>>(py: Python<'py>, v: T) -> PyResult<Py<PyAny>> {
    v.into_py_any(py)
}

/// The name of an episode end, as Python sees it.
pub(crate) fn end_name(end: Option<EpisodeEnd>) -> Option<&'static str> {
    end.map(|e| match e {
        EpisodeEnd::TimeUp => "time_up",
        EpisodeEnd::Failed => "failed",
        EpisodeEnd::Stopped => "stopped",
        EpisodeEnd::Diverged => "diverged",
    })
}

/// gymnasium's `(terminated, truncated)` of a step. Reference (early-stop) semantics: an
/// episode ended by the failure or stop rule or by divergence is terminated, one that ran out
/// of time is truncated. Full-length mode: only a divergence terminates; the end of the 10 s
/// truncates.
pub(crate) fn split_done(done: bool, end: Option<EpisodeEnd>, full_length: bool) -> (bool, bool) {
    if !done {
        return (false, false);
    }
    let diverged = end == Some(EpisodeEnd::Diverged);
    if full_length {
        (diverged, !diverged)
    } else {
        let time_up = end == Some(EpisodeEnd::TimeUp);
        (!time_up, time_up)
    }
}

fn shared_for(env: &FidvrEnv, config: sim_core::env::EnvConfig) -> Arc<EnvShared> {
    Arc::new(EnvShared {
        info: env.info().clone(),
        config,
    })
}

/// One FIDVR environment.
#[pyclass(module = "fidvr._native")]
#[derive(Debug)]
pub struct EnvCore {
    env: FidvrEnv,
    pub(crate) shared: Arc<EnvShared>,
    scenario: Option<FaultScenario>,
    running: bool,
    action: Vec<f64>,
    rust_s: f64,
    steps: u64,
}

#[pymethods]
impl EnvCore {
    /// Builds the environment: `env_config` is `rlgc`, `paper` or a TOML file; `case` a RAW
    /// that becomes the base operating point (as `--case`), `dyr` a DYR (as `--dyr`).
    #[new]
    #[pyo3(signature = (env_config = "rlgc", case = None, dyr = None, full_length = false))]
    fn new(
        py: Python<'_>,
        env_config: &str,
        case: Option<PathBuf>,
        dyr: Option<PathBuf>,
        full_length: bool,
    ) -> PyResult<EnvCore> {
        let config = with_case(load_config(env_config)?, case, dyr)?;
        let mut env = py.detach(|| build_env(&config))?;
        env.set_full_length(full_length);
        let n_act = env.info().action_size;
        Ok(EnvCore {
            shared: shared_for(&env, config),
            env,
            scenario: None,
            running: false,
            action: vec![1.0; n_act],
            rust_s: 0.0,
            steps: 0,
        })
    }

    /// Starts an episode of the scenario `id`; returns the first observation.
    fn reset<'py>(&mut self, py: Python<'py>, id: &str) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let scenario = scenario_by_id(id)?;
        check_fault_bus(&self.env, &scenario)?;
        let env = &mut self.env;
        let obs = py
            .detach(|| env.reset(&scenario).map_err(|e| e.to_string()))
            .map_err(value_error)?;
        self.scenario = Some(scenario);
        self.running = true;
        Ok(PyArray1::from_vec(py, obs))
    }

    /// One control step: `(obs, reward, terminated, truncated, info)`.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<(
        Bound<'py, PyArray1<f64>>,
        f64,
        bool,
        bool,
        Bound<'py, PyDict>,
    )> {
        if !self.running {
            return Err(PyRuntimeError::new_err(if self.scenario.is_none() {
                "call reset() before step()"
            } else {
                "the episode has ended (terminated or truncated): call reset() before step()"
            }));
        }
        let info = &self.shared.info;
        read_vector(action, &mut self.action, "action", &action_hint(info))?;
        check_finite_action(&self.action, info, "")?;
        let (env, a) = (&mut self.env, &self.action);
        let (st, spent) = py.detach(|| {
            let t = Instant::now();
            let st = env.step(a);
            (st, t.elapsed().as_secs_f64())
        });
        self.rust_s += spent;
        self.steps += 1;
        self.running = !st.done;
        let (terminated, truncated) = split_done(st.done, st.info.end, self.env.full_length());
        let d = PyDict::new(py);
        d.set_item(intern!(py, "time"), st.info.time_s)?;
        d.set_item(
            intern!(py, "shed_mw"),
            PyArray1::from_vec(py, st.info.shed_mw),
        )?;
        d.set_item(intern!(py, "remaining_load_mw"), st.info.remaining_load_mw)?;
        d.set_item(intern!(py, "failed"), st.info.failed)?;
        d.set_item(intern!(py, "diverged"), st.info.diverged)?;
        d.set_item(intern!(py, "invalid_actions"), st.info.invalid_actions)?;
        d.set_item(
            intern!(py, "unconverged_network_solutions"),
            st.info.unconverged_network_solutions,
        )?;
        d.set_item(intern!(py, "end"), end_name(st.info.end))?;
        Ok((
            PyArray1::from_vec(py, st.obs),
            st.reward,
            terminated,
            truncated,
            d,
        ))
    }

    /// Everything `fidvr env-info --json` prints (names, sizes, reward parameters), as JSON.
    #[getter]
    fn info_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.shared.info).map_err(|e| value_error(e.to_string()))
    }

    /// The environment config, as JSON.
    #[getter]
    fn config_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.shared.config).map_err(|e| value_error(e.to_string()))
    }

    /// The line naming the controller limits the initial conditions violate (None when there
    /// are none): what the CLI prints once as a warning.
    #[getter]
    fn initial_limit_summary(&self) -> Option<String> {
        self.shared.info.initial_limit_summary()
    }

    /// The scenario of the running (or last) episode.
    #[getter]
    fn scenario_id(&self) -> Option<String> {
        self.scenario.as_ref().map(|s| s.id.clone())
    }

    /// Whether an episode is running (reset and not ended).
    #[getter]
    fn running(&self) -> bool {
        self.running
    }

    /// Full-length mode (what `fidvr evaluate` runs): the failure and stop rules are reported
    /// in `info["end"]` but the episode runs its 10 s.
    #[getter]
    fn get_full_length(&self) -> bool {
        self.env.full_length()
    }

    #[setter]
    fn set_full_length(&mut self, on: bool) {
        self.env.set_full_length(on);
    }

    /// Seconds spent inside the Rust step (`FidvrEnv::step`) since the last
    /// `reset_counters()`, and the steps taken: the benchmark's reference.
    #[getter]
    fn rust_step_seconds(&self) -> f64 {
        self.rust_s
    }

    #[getter]
    fn step_count(&self) -> u64 {
        self.steps
    }

    fn reset_counters(&mut self) {
        self.rust_s = 0.0;
        self.steps = 0;
    }
}

/// N FIDVR environments stepped on Rust threads.
#[pyclass(module = "fidvr._native")]
#[derive(Debug)]
pub struct VecEnvCore {
    pool: Pool,
    pub(crate) shared: Arc<EnvShared>,
    n: usize,
    full_length: bool,
    actions: Vec<f64>,
}

impl VecEnvCore {
    /// Validates the reset requests (one entry per sub-environment) and sets the jobs.
    fn set_resets(&self, resets: &[Option<String>]) -> PyResult<Vec<bool>> {
        if resets.len() != self.n {
            return Err(value_error(format!(
                "{} reset entries for {} sub-environments",
                resets.len(),
                self.n
            )));
        }
        let mut scenarios = Vec::with_capacity(self.n);
        for (i, r) in resets.iter().enumerate() {
            scenarios.push(match r {
                None => None,
                Some(id) => {
                    let s = scenario_by_id(id)?;
                    check_fault_bus(&lock(&self.pool.slots[i]).env, &s)?;
                    Some(s)
                }
            });
        }
        let mut reset = vec![false; self.n];
        for (i, s) in scenarios.into_iter().enumerate() {
            if let Some(s) = s {
                lock(&self.pool.slots[i]).job = Job::Reset(s);
                reset[i] = true;
            }
        }
        Ok(reset)
    }

    /// Runs the jobs with the GIL released; clears them and raises the first error.
    fn run(&self, py: Python<'_>) -> PyResult<()> {
        let pool = &self.pool;
        py.detach(|| pool.run());
        let mut first = None;
        for (i, slot) in self.pool.slots.iter().enumerate() {
            let mut s = lock(slot);
            s.job = Job::Idle;
            if let Some(e) = s.out.error.take() {
                first.get_or_insert(format!("sub-environment {i}: {e}"));
            }
        }
        first.map_or(Ok(()), |e| Err(value_error(e)))
    }

    fn observations<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let o = self.shared.info.observation_size;
        let mut flat = Vec::with_capacity(self.n * o);
        for slot in self.pool.slots.iter() {
            flat.extend_from_slice(&lock(slot).out.obs);
        }
        Array2::from_shape_vec((self.n, o), flat)
            .expect("n x observation values")
            .into_pyarray(py)
    }
}

#[pymethods]
impl VecEnvCore {
    /// `num_envs` environments of one config, stepped by `num_threads` threads (default: one
    /// per core, at most one per environment).
    #[new]
    #[pyo3(signature = (num_envs, env_config = "rlgc", case = None, dyr = None, num_threads = None, full_length = false))]
    fn new(
        py: Python<'_>,
        num_envs: usize,
        env_config: &str,
        case: Option<PathBuf>,
        dyr: Option<PathBuf>,
        num_threads: Option<usize>,
        full_length: bool,
    ) -> PyResult<VecEnvCore> {
        if num_envs == 0 {
            return Err(value_error("num_envs must be at least 1"));
        }
        if num_threads == Some(0) {
            return Err(value_error("num_threads must be at least 1"));
        }
        let config = with_case(load_config(env_config)?, case, dyr)?;
        let threads = num_threads
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
            .min(num_envs);
        // Build the environments in parallel too (each prepares its operating points).
        let built: Vec<Result<FidvrEnv, String>> = py.detach(|| {
            let next = std::sync::atomic::AtomicUsize::new(0);
            let out = std::sync::Mutex::new((0..num_envs).map(|_| None).collect::<Vec<_>>());
            std::thread::scope(|s| {
                for _ in 0..threads {
                    s.spawn(|| loop {
                        let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if k >= num_envs {
                            break;
                        }
                        let r = std::panic::catch_unwind(|| {
                            FidvrEnv::new(&config).map_err(|e| e.to_string())
                        })
                        .unwrap_or_else(|_| Err("internal error: building panicked".into()));
                        out.lock().unwrap_or_else(|e| e.into_inner())[k] = Some(r);
                    });
                }
            });
            out.into_inner()
                .unwrap_or_else(|e| e.into_inner())
                .into_iter()
                .map(|r| r.unwrap_or_else(|| Err("not built".into())))
                .collect()
        });
        let mut envs = Vec::with_capacity(num_envs);
        for r in built {
            let mut env = r.map_err(value_error)?;
            env.set_full_length(full_length);
            envs.push(env);
        }
        let shared = shared_for(&envs[0], config);
        let n_act = shared.info.action_size;
        let pool = Pool::new(envs.into_iter().map(Slot::new).collect(), threads)
            .map_err(|e| PyRuntimeError::new_err(format!("cannot start threads: {e}")))?;
        Ok(VecEnvCore {
            pool,
            shared,
            n: num_envs,
            full_length,
            actions: vec![1.0; num_envs * n_act],
        })
    }

    /// Everything `fidvr env-info --json` prints (names, sizes, reward parameters), as JSON.
    #[getter]
    fn info_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.shared.info).map_err(|e| value_error(e.to_string()))
    }

    /// The environment config, as JSON.
    #[getter]
    fn config_json(&self) -> PyResult<String> {
        serde_json::to_string(&self.shared.config).map_err(|e| value_error(e.to_string()))
    }

    /// The line naming the controller limits the initial conditions violate (None when there
    /// are none): what the CLI prints once as a warning.
    #[getter]
    fn initial_limit_summary(&self) -> Option<String> {
        self.shared.info.initial_limit_summary()
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.n
    }

    #[getter]
    fn num_threads(&self) -> usize {
        self.pool.threads()
    }

    /// Resets the sub-environments whose entry is a scenario id (None: left as they are);
    /// returns every sub-environment's current observation, `(num_envs, observation_size)`.
    fn reset<'py>(
        &mut self,
        py: Python<'py>,
        resets: Vec<Option<String>>,
    ) -> PyResult<Bound<'py, PyArray2<f64>>> {
        self.set_resets(&resets)?;
        self.run(py)?;
        Ok(self.observations(py))
    }

    /// One control step of every sub-environment: row `i` of `actions` for those whose
    /// `resets[i]` is None, a reset to that scenario for the others (their action is ignored:
    /// gymnasium's next-step autoreset). Returns `(obs, rewards, terminated, truncated,
    /// info, ended)`: `info` a dict of arrays over the sub-environments with their `_key`
    /// masks, `ended` the sub-environments whose episode ended in this step.
    #[allow(clippy::type_complexity)]
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: &Bound<'py, PyAny>,
        resets: Vec<Option<String>>,
    ) -> PyResult<(
        Bound<'py, PyArray2<f64>>,
        Bound<'py, PyArray1<f64>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyArray1<bool>>,
        Bound<'py, PyDict>,
        Vec<usize>,
    )> {
        let info = &self.shared.info;
        let n_act = info.action_size;
        let a = as_f64_array(actions)?;
        if a.shape() != [self.n, n_act] {
            return Err(value_error(format!(
                "actions have shape {}; this vector environment takes {}: one row per sub-environment, {}",
                shape_str(a.shape()),
                shape_str(&[self.n, n_act]),
                action_hint(info)
            )));
        }
        for (o, v) in self.actions.iter_mut().zip(a.as_array().iter()) {
            *o = *v;
        }
        if resets.len() != self.n {
            return Err(value_error(format!(
                "{} reset entries for {} sub-environments",
                resets.len(),
                self.n
            )));
        }
        for (i, r) in resets.iter().enumerate() {
            if r.is_some() {
                continue;
            }
            let row = &self.actions[i * n_act..(i + 1) * n_act];
            check_finite_action(row, info, &format!("sub-environment {i}: "))?;
            let s = lock(&self.pool.slots[i]);
            if !s.running {
                return Err(PyRuntimeError::new_err(format!(
                    "sub-environment {i}: {}",
                    if s.scenario.is_none() {
                        "call reset() before step()"
                    } else {
                        "the episode has ended: reset it before stepping it"
                    }
                )));
            }
        }
        let reset = self.set_resets(&resets)?;
        for (i, slot) in self.pool.slots.iter().enumerate() {
            if !reset[i] {
                let mut s = lock(slot);
                s.action
                    .copy_from_slice(&self.actions[i * n_act..(i + 1) * n_act]);
                s.job = Job::Step;
            }
        }
        self.run(py)?;
        let n = self.n;
        let mut rewards = Vec::with_capacity(n);
        let mut terminated = Vec::with_capacity(n);
        let mut truncated = Vec::with_capacity(n);
        let mut time = Vec::with_capacity(n);
        let mut shed = Vec::with_capacity(n * n_act);
        let mut remaining = Vec::with_capacity(n);
        let mut failed = Vec::with_capacity(n);
        let mut invalid = Vec::with_capacity(n);
        let mut unconverged = Vec::with_capacity(n);
        let mut diverged = Vec::with_capacity(n);
        let mut end = Vec::with_capacity(n);
        let mut scenario = Vec::with_capacity(n);
        let mut ended = Vec::new();
        for (i, slot) in self.pool.slots.iter().enumerate() {
            let s = lock(slot);
            let o = &s.out;
            let (te, tr) = split_done(o.done, o.end, self.full_length);
            if te || tr {
                ended.push(i);
            }
            rewards.push(o.reward);
            terminated.push(te);
            truncated.push(tr);
            time.push(o.time_s);
            shed.extend_from_slice(&o.shed_mw);
            remaining.push(o.remaining_load_mw);
            failed.push(o.failed);
            invalid.push(o.invalid_actions as i64);
            unconverged.push(o.unconverged_network_solutions as i64);
            diverged.push(object(py, o.diverged.as_deref())?);
            end.push(object(py, end_name(o.end))?);
            scenario.push(object(py, s.scenario.as_ref().map(|s| s.id.as_str()))?);
        }
        // gymnasium's vector info: every key with its `_key` mask (all sub-environments
        // report every key).
        let d = PyDict::new(py);
        let put = |(key, mask): (&Bound<'py, PyString>, &Bound<'py, PyString>),
                   value: Bound<'py, PyAny>|
         -> PyResult<()> {
            d.set_item(key, value)?;
            d.set_item(mask, PyArray1::from_vec(py, vec![true; n]))
        };
        put(
            (intern!(py, "time"), intern!(py, "_time")),
            PyArray1::from_vec(py, time).into_any(),
        )?;
        put(
            (intern!(py, "shed_mw"), intern!(py, "_shed_mw")),
            Array2::from_shape_vec((n, n_act), shed)
                .expect("n x actions values")
                .into_pyarray(py)
                .into_any(),
        )?;
        put(
            (
                intern!(py, "remaining_load_mw"),
                intern!(py, "_remaining_load_mw"),
            ),
            PyArray1::from_vec(py, remaining).into_any(),
        )?;
        put(
            (intern!(py, "failed"), intern!(py, "_failed")),
            PyArray1::from_vec(py, failed).into_any(),
        )?;
        put(
            (
                intern!(py, "invalid_actions"),
                intern!(py, "_invalid_actions"),
            ),
            PyArray1::from_vec(py, invalid).into_any(),
        )?;
        put(
            (
                intern!(py, "unconverged_network_solutions"),
                intern!(py, "_unconverged_network_solutions"),
            ),
            PyArray1::from_vec(py, unconverged).into_any(),
        )?;
        put(
            (intern!(py, "diverged"), intern!(py, "_diverged")),
            PyArray1::from_vec(py, diverged).into_any(),
        )?;
        put(
            (intern!(py, "end"), intern!(py, "_end")),
            PyArray1::from_vec(py, end).into_any(),
        )?;
        put(
            (intern!(py, "scenario"), intern!(py, "_scenario")),
            PyArray1::from_vec(py, scenario).into_any(),
        )?;
        put(
            (intern!(py, "reset"), intern!(py, "_reset")),
            PyArray1::from_vec(py, reset).into_any(),
        )?;
        Ok((
            self.observations(py),
            PyArray1::from_vec(py, rewards),
            PyArray1::from_vec(py, terminated),
            PyArray1::from_vec(py, truncated),
            d,
            ended,
        ))
    }

    /// The scenario of each sub-environment's running (or last) episode.
    #[getter]
    fn scenario_ids(&self) -> Vec<Option<String>> {
        self.pool
            .slots
            .iter()
            .map(|s| lock(s).scenario.as_ref().map(|s| s.id.clone()))
            .collect()
    }

    /// Whether each sub-environment has an episode running.
    #[getter]
    fn running(&self) -> Vec<bool> {
        self.pool.slots.iter().map(|s| lock(s).running).collect()
    }

    #[getter]
    fn full_length(&self) -> bool {
        self.full_length
    }

    /// Seconds spent inside the Rust steps, summed over the sub-environments, and the steps
    /// taken, since the last `reset_counters()`.
    #[getter]
    fn rust_step_seconds(&self) -> f64 {
        self.pool.slots.iter().map(|s| lock(s).rust_s).sum()
    }

    #[getter]
    fn step_count(&self) -> u64 {
        self.pool.slots.iter().map(|s| lock(s).steps).sum()
    }

    fn reset_counters(&mut self) {
        for s in self.pool.slots.iter() {
            let mut s = lock(s);
            s.rust_s = 0.0;
            s.steps = 0;
        }
    }
}
