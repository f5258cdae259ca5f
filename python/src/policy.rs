//! Policies: the baselines of `sim_core::env::policy` and trained policies (`policy.json` of
//! `fidvr train`), acting on observations from Python.

use std::path::PathBuf;
use std::sync::Arc;

use es_core::evaluation::LearnedPolicy;
use es_core::mask::{self, MaskKind};
use es_core::train::TrainedPolicy;
use es_core::PolicyShape;
use numpy::PyArray1;
use pyo3::exceptions::{PyRuntimeError, PyTypeError};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use sim_core::env::policy::DEFAULT_UVLS_STAGES;
use sim_core::env::{NoControl, Policy, Threshold, Uvls};
use sim_core::scenario::FaultScenario;

use crate::env::{read_vector, EnvCore, VecEnvCore};
use crate::{default_shared, io_error, scenario_by_id, value_error, EnvShared};

/// The environment description of `env` (an `EnvCore` or `VecEnvCore`), or of the default
/// environment (`rlgc`) when None.
fn shared_of(env: Option<&Bound<'_, PyAny>>) -> PyResult<Arc<EnvShared>> {
    let Some(env) = env else {
        return default_shared();
    };
    if let Ok(e) = env.extract::<PyRef<'_, EnvCore>>() {
        return Ok(Arc::clone(&e.shared));
    }
    if let Ok(e) = env.extract::<PyRef<'_, VecEnvCore>>() {
        return Ok(Arc::clone(&e.shared));
    }
    Err(PyTypeError::new_err(
        "expected a fidvr environment (fidvr.FidvrEnv or fidvr.FidvrVectorEnv)",
    ))
}

fn obs_hint(shared: &EnvShared) -> String {
    format!(
        "the environment's observation ({} bus voltages, then {} remaining load fractions)",
        shared.info.observed_buses.len(),
        shared.info.action_size
    )
}

/// A built-in policy: `none`, `uvls` (the default relay stages) or `threshold` (the config's
/// `[threshold]`).
#[pyclass(module = "fidvr._native")]
pub struct BaselineCore {
    policy: Box<dyn Policy + Send + Sync>,
    name: String,
    shared: Arc<EnvShared>,
    obs: Vec<f64>,
    reset_done: bool,
}

impl std::fmt::Debug for BaselineCore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BaselineCore")
            .field("name", &self.name)
            .finish()
    }
}

#[pymethods]
impl BaselineCore {
    #[new]
    #[pyo3(signature = (name, env = None))]
    fn new(name: &str, env: Option<&Bound<'_, PyAny>>) -> PyResult<BaselineCore> {
        let shared = shared_of(env)?;
        let (info, config) = (&shared.info, &shared.config);
        let policy: Box<dyn Policy + Send + Sync> = match name {
            "none" => Box::new(NoControl),
            "uvls" => Box::new(Uvls::new(info, &DEFAULT_UVLS_STAGES).map_err(value_error)?),
            "threshold" => Box::new(Threshold::new(info, config.threshold).map_err(value_error)?),
            _ => {
                return Err(value_error(format!(
                    "unknown policy {name:?}; expected none, uvls or threshold (fidvr.Policy.load reads a policy.json of `fidvr train`)"
                )))
            }
        };
        Ok(BaselineCore {
            policy,
            name: name.to_string(),
            obs: vec![0.0; shared.info.observation_size],
            shared,
            reset_done: false,
        })
    }

    #[getter]
    fn name(&self) -> String {
        self.name.clone()
    }

    /// Starts an episode of scenario `id` (the policy learns its fault times).
    fn reset(&mut self, id: &str) -> PyResult<()> {
        let s = scenario_by_id(id)?;
        self.policy.reset(&s);
        self.reset_done = true;
        Ok(())
    }

    /// The action for this observation (one call per control step from t = 0).
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        if !self.reset_done {
            return Err(PyRuntimeError::new_err(
                "call reset(scenario) before act(): the policy needs the scenario's fault times",
            ));
        }
        read_vector(obs, &mut self.obs, "observation", &obs_hint(&self.shared))?;
        let mut action = vec![1.0; self.shared.info.action_size];
        self.policy.act(&self.obs, &mut action);
        Ok(PyArray1::from_vec(py, action))
    }
}

/// A trained policy with its recurrent state, mask and latent: `es_core`'s learned-policy
/// adapter (the one `fidvr evaluate` and the workers act through) behind Python.
#[pyclass(module = "fidvr._native")]
#[derive(Debug, Clone)]
pub struct LearnedCore {
    tp: Arc<TrainedPolicy>,
    learned: LearnedPolicy,
    mean_latent: Vec<f64>,
    obs: Vec<f64>,
    steps: usize,
    t_clear: Option<f64>,
    scenario: Option<String>,
    path: String,
    hint: String,
}

/// The parameter count of a shape, None on overflow (a malformed file).
fn n_params(s: &PolicyShape) -> Option<usize> {
    let x = s.observation.checked_add(s.latent)?;
    let (h, f) = (s.lstm, s.fc);
    let o = s.actions.checked_add(s.criteria)?;
    let lstm = 4usize.checked_mul(h)?.checked_mul(x.checked_add(h)?)?;
    let rest = [
        4usize.checked_mul(h)?,
        f.checked_mul(h)?,
        f,
        o.checked_mul(f)?,
        o,
    ];
    rest.iter().try_fold(lstm, |acc, v| acc.checked_add(*v))
}

/// Reads a trained policy and checks it against the environment and against itself (so that
/// acting can never index out of bounds).
fn read_trained_policy(path: &std::path::Path, shared: &EnvShared) -> PyResult<TrainedPolicy> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| io_error(format!("cannot read {}: {e}", path.display()), &e))?;
    let tp: TrainedPolicy = serde_json::from_str(&text)
        .map_err(|e| value_error(format!("{} is not a trained policy: {e}", path.display())))?;
    let info = &shared.info;
    let bad =
        |what: String| value_error(format!("{} is not a usable policy: {what}", path.display()));
    if tp.shape.observation != info.observation_size || tp.shape.actions != info.action_size {
        return Err(value_error(format!(
            "{} was trained for {} observations and {} actions; this environment has {} and {}",
            path.display(),
            tp.shape.observation,
            tp.shape.actions,
            info.observation_size,
            info.action_size
        )));
    }
    let want = n_params(&tp.shape);
    if want != Some(tp.params.len()) {
        return Err(bad(format!(
            "{} parameters where its shape needs {}",
            tp.params.len(),
            want.map_or("more than fit in memory".into(), |n| n.to_string())
        )));
    }
    let obs = tp.shape.observation;
    if tp.normalizer.mean.len() != obs || tp.normalizer.inv_std.len() != obs {
        return Err(bad(format!(
            "normalization of {} / {} inputs for {obs} observations",
            tp.normalizer.mean.len(),
            tp.normalizer.inv_std.len()
        )));
    }
    if tp.latents.dim != tp.shape.latent {
        return Err(bad(format!(
            "latents of {} values for a latent input of {}",
            tp.latents.dim, tp.shape.latent
        )));
    }
    if let Some((id, l)) = tp
        .latents
        .latents
        .iter()
        .find(|(_, l)| l.len() != tp.latents.dim)
    {
        return Err(bad(format!(
            "the latent of {id} has {} values, not {}",
            l.len(),
            tp.latents.dim
        )));
    }
    if tp.mask == MaskKind::Trainable && tp.shape.criteria < mask::FIXED_CRITERION.len() {
        return Err(bad(format!(
            "a trainable mask needs {} criterion outputs, the shape has {}",
            mask::FIXED_CRITERION.len(),
            tp.shape.criteria
        )));
    }
    // Trained for this environment: config name, case files and episode settings.
    tp.check_environment(&info.config, &info.case_digest, &info.settings)
        .map_err(bad)?;
    Ok(tp)
}

fn mask_name(m: MaskKind) -> &'static str {
    match m {
        MaskKind::None => "none",
        MaskKind::Fixed => "fixed",
        MaskKind::Trainable => "trainable",
    }
}

impl LearnedCore {
    fn check_latent(&self, latent: &[f64]) -> PyResult<()> {
        if latent.len() != self.tp.latents.dim {
            return Err(value_error(format!(
                "latent of {} values; this policy reads {}",
                latent.len(),
                self.tp.latents.dim
            )));
        }
        if latent.iter().any(|v| !v.is_finite()) {
            return Err(value_error("the latent must be finite"));
        }
        Ok(())
    }
}

#[pymethods]
impl LearnedCore {
    /// Reads `policy.json` of `fidvr train` and checks it against `env` (default: the `rlgc`
    /// environment).
    #[staticmethod]
    #[pyo3(signature = (path, env = None))]
    fn load(
        py: Python<'_>,
        path: PathBuf,
        env: Option<&Bound<'_, PyAny>>,
    ) -> PyResult<LearnedCore> {
        let shared = match env {
            Some(e) => shared_of(Some(e))?,
            None => py.detach(default_shared)?,
        };
        let tp = Arc::new(read_trained_policy(&path, &shared)?);
        // As `fidvr evaluate --adaptation-budget 0`: the mean of the training latents (zeros
        // without any).
        let mean_latent = tp.latents.mean();
        let learned = LearnedPolicy::new(Arc::clone(&tp), &shared.info, mean_latent.clone())
            .map_err(|e| value_error(format!("{}: {e}", path.display())))?;
        Ok(LearnedCore {
            learned,
            mean_latent,
            obs: vec![0.0; tp.shape.observation],
            steps: 0,
            t_clear: None,
            scenario: None,
            path: path.display().to_string(),
            hint: obs_hint(&shared),
            tp,
        })
    }

    /// Starts an episode of scenario `id`: zero recurrent state, and the scenario's training
    /// latent (the mean training latent on a scenario it was not trained on), or `latent`.
    #[pyo3(signature = (id, latent = None))]
    fn reset(&mut self, id: &str, latent: Option<Vec<f64>>) -> PyResult<()> {
        let s: FaultScenario = scenario_by_id(id)?;
        let latent = match latent {
            Some(l) => {
                self.check_latent(&l)?;
                l
            }
            None => self
                .tp
                .latents
                .latents
                .get(&s.id)
                .cloned()
                .unwrap_or_else(|| self.mean_latent.clone()),
        };
        self.learned
            .set_latent(latent)
            .map_err(|e| value_error(e.to_string()))?;
        Policy::reset(&mut self.learned, &s);
        self.steps = 0;
        self.t_clear = Some(s.fault_start_s + s.fault_duration_s);
        self.scenario = Some(s.id);
        Ok(())
    }

    /// The action for this observation. `time` is the simulated time at the start of the
    /// control step (`info["time"]` of the previous step, 0 after a reset): what `fidvr
    /// evaluate` and `fidvr simulate --policy FILE` use for the mask. Without it the policy
    /// counts its steps (control steps x 0.1 s).
    #[pyo3(signature = (obs, time = None))]
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        obs: &Bound<'py, PyAny>,
        time: Option<f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        if self.t_clear.is_none() {
            return Err(PyRuntimeError::new_err(
                "call reset(scenario) before act(): the policy needs the scenario's latent and clearing time",
            ));
        }
        read_vector(obs, &mut self.obs, "observation", &self.hint)?;
        let mut action = vec![0.0; self.tp.shape.actions];
        match time {
            Some(t) => self.learned.act_at(t, &self.obs, &mut action),
            // The adapter counts its control steps.
            None => Policy::act(&mut self.learned, &self.obs, &mut action),
        }
        self.steps += 1;
        Ok(PyArray1::from_vec(py, action))
    }

    /// The latent the policy reads in this episode.
    #[getter]
    fn latent<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.learned.latent())
    }

    #[setter]
    fn set_latent(&mut self, latent: Vec<f64>) -> PyResult<()> {
        self.check_latent(&latent)?;
        self.learned
            .set_latent(latent)
            .map_err(|e| value_error(e.to_string()))
    }

    /// The mean of the training latents (what an unseen scenario gets).
    #[getter]
    fn mean_latent<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, &self.mean_latent)
    }

    /// The training scenarios' latents by id.
    #[getter]
    fn training_latents<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for (id, l) in &self.tp.latents.latents {
            d.set_item(id, PyArray1::from_slice(py, l))?;
        }
        Ok(d)
    }

    /// `none`, `fixed` or `trainable`.
    #[getter]
    fn mask(&self) -> &'static str {
        mask_name(self.tp.mask)
    }

    /// The criteria of the last step (`[Vth1, Vth2, Vth3, t1, t2]` for the trainable mask).
    #[getter]
    fn criteria<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        PyArray1::from_slice(py, self.learned.criteria())
    }

    /// Sizes: observation, latent, lstm, fc, actions, criteria.
    #[getter]
    fn shape<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.tp.shape;
        let d = PyDict::new(py);
        for (k, v) in [
            ("observation", s.observation),
            ("latent", s.latent),
            ("lstm", s.lstm),
            ("fc", s.fc),
            ("actions", s.actions),
            ("criteria", s.criteria),
        ] {
            d.set_item(k, v)?;
        }
        Ok(d)
    }

    #[getter]
    fn n_params(&self) -> usize {
        self.tp.params.len()
    }

    /// The scenario of the running episode.
    #[getter]
    fn scenario_id(&self) -> Option<String> {
        self.scenario.clone()
    }

    #[getter]
    fn path(&self) -> String {
        self.path.clone()
    }

    /// Control steps acted in this episode.
    #[getter]
    fn steps(&self) -> usize {
        self.steps
    }

    /// An independent copy (recurrent state included): one per environment of a vector
    /// environment.
    fn clone(&self) -> LearnedCore {
        Clone::clone(self)
    }
}
