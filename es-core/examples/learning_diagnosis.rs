//! Why the ES training curves stay flat at the two-core budget (issue 15, item 6), measured on
//! the rlgc environment on ONE thread. Subcommands (each writes CSVs into `--out`, default
//! `results/learning-diagnosis`):
//!
//! - `time`: seconds per episode of a few policies.
//! - `sweep --method M --init I [--sigmas 0.05,0.1,...] [--dirs 8]`: the spread of perturbed
//!   rewards against sigma on 12 fixed training scenarios (3 faults x 4 operating points).
//! - `signal --method M --init I --sigma S [--dirs 64]`: a pool of `dirs` antithetic
//!   directions rolled out on all 36 training scenarios; from it, offline: the cosine between
//!   two independent gradient estimates (disjoint direction sets, scenarios drawn as the
//!   trainer draws them) for N and m, the consistency of `r+ - r-` across scenarios, the share
//!   of the direction-to-direction reward variance carried by the -10000 failure penalty; then
//!   the update test: the update the optimizer would take from N = 16, m = 4 (and the full
//!   pool's) applied with + and - sign and scored on all 36 scenarios.
//! - `update --method M --init I --sigma S --step E [--repeats 8 --N 16 --m 4 --estimators
//!   ars,ranks-ars --scales 1,3]`: the update test again, offline from a `signal` pool's CSV, for
//!   several estimators and step scales.
//! - `train --method M --init I --sigma S --step E [--dirs 16 --top 8 --m 4 --iterations 30
//!   --eval-every 5 --shaping raw|ranks --cliff 10000 --decay D --seed K --tag T]`: a short
//!   training run through `Trainer` (its own batches, run locally), evaluated on all 36
//!   training scenarios; `--shaping ranks` replaces each perturbation rollout's reward by its
//!   centered rank among the 2N rollouts of the same scenario (the trainer then averages over
//!   the m scenarios as usual); `--cliff X` replaces the -10000 failure reward by -X in the
//!   perturbation rollouts only. Evaluations always use the environment's own reward.
//!
//! `cargo run --release -p es-core --example learning_diagnosis -- <subcommand> [options]`
//!
//! Every measurement with perturbed policies uses a warm observation normalization: the
//! statistics of 64 perturbation rollouts (8 directions, both signs, 4 scenarios) at the
//! same sigma with the identity normalization, as the trainer's first iteration collects them,
//! frozen (what iterations 1 and later run with).

use std::collections::HashMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use es_core::noise::{self, perturbation_in_basis, Domain};
use es_core::policy::{LstmPolicy, PolicyShape};
use es_core::train::{run_tasks, PolicyInit, Progress, TrainConfig, Trainer};
use es_core::work::{RolloutSettings, RolloutTask, TaskOutcome, VersionContext};
use es_core::{Normalizer, RunningStat};
use rand_chacha::ChaCha8Rng;
use sim_core::env::{EnvConfig, Environment, FidvrEnv};
use sim_core::scenario::{FaultScenario, ScenarioSet};

const FAILURE: f64 = -10000.0;
/// Seed of the measurement perturbations and draws (not a training seed).
const DIAG_SEED: u64 = 15_006;

type Args = HashMap<String, String>;

fn parse_args(v: &[String]) -> Args {
    let mut a = HashMap::new();
    let mut i = 0;
    while i < v.len() {
        let k = v[i].trim_start_matches("--").to_string();
        let val = v.get(i + 1).cloned().unwrap_or_default();
        a.insert(k, val);
        i += 2;
    }
    a
}

fn get<T: std::str::FromStr>(a: &Args, k: &str, d: T) -> T {
    a.get(k)
        .map(|s| {
            s.parse()
                .unwrap_or_else(|_| panic!("--{k} {s}: not a value"))
        })
        .unwrap_or(d)
}

fn get_s(a: &Args, k: &str, d: &str) -> String {
    a.get(k).cloned().unwrap_or_else(|| d.to_string())
}

/// The comparison's training config for `method`, with the given overrides.
#[allow(clippy::too_many_arguments)]
fn config(
    method: &str,
    init: &str,
    sigma: f64,
    step: f64,
    dirs: u32,
    top: u32,
    m: usize,
    iterations: u64,
    eval_every: u64,
    decay: f64,
    seed: u64,
) -> TrainConfig {
    let text = format!(
        r#"
method = "{method}"
iterations = {iterations}
scenarios_per_direction = {m}
rollout_length = 0
eval_every = {eval_every}
checkpoint_every = 1000
[policy]
lstm = 32
fc = 32
init = "{init}"
[optimizer]
directions = {dirs}
top_directions = {top}
sigma = {sigma}
step_size = {step}
alpha = 0.5
subspace = 8
decay = {decay}
seed = {seed}
[mso]
latent_dim = 16
inner_iterations = 20
evaluations = 12
"#
    );
    TrainConfig::from_toml(&text).expect("a valid config")
}

struct Setup {
    env: FidvrEnv,
    scenarios: Vec<FaultScenario>,
    index: Vec<usize>,
    obs: usize,
    act: usize,
}

impl Setup {
    fn new() -> Setup {
        let t = Instant::now();
        let env = FidvrEnv::new(&EnvConfig::builtin("rlgc").unwrap()).expect("the environment");
        let index = env.info().action_voltage_index().unwrap();
        let (obs, act) = (env.observation_size(), env.action_size());
        eprintln!(
            "environment built in {:.1} s ({} observations, {} actions)",
            t.elapsed().as_secs_f64(),
            obs,
            act
        );
        Setup {
            env,
            scenarios: ScenarioSet::Train.scenarios(),
            index,
            obs,
            act,
        }
    }
}

/// A policy to probe: shape, rollout settings, starting parameters, latent.
struct Probe {
    shape: PolicyShape,
    settings: RolloutSettings,
    theta: Vec<f64>,
    latent: Vec<f64>,
}

fn probe(s: &Setup, method: &str, init: &str) -> Probe {
    let c = config(method, init, 0.5, 0.05, 16, 8, 4, 1, 1, 1.0, 1);
    let shape = c.policy_shape(s.obs, s.act);
    let policy = LstmPolicy::new(shape);
    let mut theta = vec![0.0; shape.n_params()];
    if c.policy.init == PolicyInit::NoShedding {
        theta[policy.action_bias_range()]
            .iter_mut()
            .for_each(|b| *b = 3.0);
    }
    Probe {
        shape,
        settings: c.rollout_settings(s.index.clone()),
        theta,
        latent: vec![0.0; c.latent_dim()],
    }
}

fn context(_p: &Probe, theta: &[f64], sigma: f64, normalizer: &Normalizer) -> VersionContext {
    VersionContext {
        version: 0,
        seed: DIAG_SEED,
        sigma,
        alpha: 1.0,
        basis_k: 0,
        basis: Vec::new(),
        params: theta.to_vec(),
        normalizer: normalizer.clone(),
    }
}

fn run(s: &mut Setup, p: &Probe, ctx: &VersionContext, tasks: &[RolloutTask]) -> Vec<TaskOutcome> {
    run_tasks(
        std::slice::from_mut(&mut s.env),
        1,
        p.shape,
        ctx,
        &p.settings,
        &s.scenarios,
        tasks,
    )
    .expect("rollouts")
}

fn task(p: &Probe, pert: Option<(u32, f64)>, scenario: usize, stats: bool) -> RolloutTask {
    RolloutTask {
        perturbation: pert,
        scenario,
        latent: p.latent.clone(),
        record_stats: stats,
    }
}

/// `m` distinct scenarios out of `n`, drawn as the trainer draws them.
fn draw(rng: &mut ChaCha8Rng, n: usize, m: usize) -> Vec<usize> {
    let mut pool: Vec<usize> = (0..n).collect();
    let mut out = Vec::with_capacity(m);
    for _ in 0..m.min(n) {
        let k = noise::below(rng, pool.len() as u64) as usize;
        out.push(pool.swap_remove(k));
    }
    out
}

fn shuffle(rng: &mut ChaCha8Rng, v: &mut [usize]) {
    for i in (1..v.len()).rev() {
        let j = noise::below(rng, (i + 1) as u64) as usize;
        v.swap(i, j);
    }
}

/// The normalization after a first iteration at `sigma`: 8 directions (of a stream the
/// measurements do not use), both signs, 4 scenarios, identity normalization.
fn warm_normalizer(s: &mut Setup, p: &Probe, sigma: f64) -> Normalizer {
    let id = Normalizer::identity(s.obs);
    let mut ctx = context(p, &p.theta, sigma, &id);
    ctx.version = 1_000_000;
    let mut rng = noise::stream(DIAG_SEED, Domain::Scenarios, 1_000_000, 0);
    let chosen = draw(&mut rng, s.scenarios.len(), 4);
    let mut tasks = Vec::new();
    for d in 0..8 {
        for sign in [1.0, -1.0] {
            for &sc in &chosen {
                tasks.push(task(p, Some((d, sign)), sc, true));
            }
        }
    }
    let out = run(s, p, &ctx, &tasks);
    let mut st = RunningStat::new(s.obs);
    for o in &out {
        if let Some(x) = &o.stats {
            st.merge(x);
        }
    }
    st.snapshot()
}

fn mean(x: &[f64]) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    x.iter().sum::<f64>() / x.len() as f64
}

fn sd(x: &[f64]) -> f64 {
    if x.len() < 2 {
        return 0.0;
    }
    let m = mean(x);
    (x.iter().map(|v| (v - m).powi(2)).sum::<f64>() / x.len() as f64).sqrt()
}

fn corr(a: &[f64], b: &[f64]) -> f64 {
    let (ma, mb) = (mean(a), mean(b));
    let mut sab = 0.0;
    let mut saa = 0.0;
    let mut sbb = 0.0;
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma).powi(2);
        sbb += (y - mb).powi(2);
    }
    if saa == 0.0 || sbb == 0.0 {
        return f64::NAN;
    }
    sab / (saa * sbb).sqrt()
}

fn out_dir(a: &Args) -> PathBuf {
    let d = PathBuf::from(get_s(a, "out", "results/learning-diagnosis"));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn csv(path: &Path, header: &str, append: bool) -> File {
    let exists = path.exists();
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .write(true)
        .append(append)
        .truncate(!append)
        .open(path)
        .unwrap();
    if !append || !exists {
        writeln!(f, "{header}").unwrap();
    }
    f
}

fn evaluate(
    s: &mut Setup,
    p: &Probe,
    theta: &[f64],
    norm: &Normalizer,
    sc: &[usize],
) -> (f64, usize, Vec<f64>) {
    let ctx = context(p, theta, 0.0, norm);
    let tasks: Vec<RolloutTask> = sc.iter().map(|&k| task(p, None, k, false)).collect();
    let out = run(s, p, &ctx, &tasks);
    let r: Vec<f64> = out.iter().map(|o| o.reward).collect();
    (mean(&r), out.iter().filter(|o| o.failed).count(), r)
}

// ------------------------------------------------------------------------------------------
// time

fn cmd_time(_a: &Args) {
    let mut s = Setup::new();
    for (method, init) in [
        ("guided-meta-es-tam", "zeros"),
        ("guided-meta-es-tam", "no-shedding"),
        ("ars", "zeros"),
        ("ars", "no-shedding"),
    ] {
        let p = probe(&s, method, init);
        let norm = Normalizer::identity(s.obs);
        let all: Vec<usize> = (0..s.scenarios.len()).collect();
        let t = Instant::now();
        let (r, f, _) = evaluate(&mut s, &p, &p.theta.clone(), &norm, &all);
        let dt = t.elapsed().as_secs_f64();
        let ctx = context(&p, &p.theta, 0.5, &norm);
        let tasks: Vec<RolloutTask> = (0..12u32)
            .map(|k| task(&p, Some((k / 4, 1.0)), 3 * k as usize, true))
            .collect();
        let t2 = Instant::now();
        let out = run(&mut s, &p, &ctx, &tasks);
        let dt2 = t2.elapsed().as_secs_f64();
        let steps: u32 = out.iter().map(|o| o.steps).sum();
        println!(
            "{method} {init}: unperturbed on 36: mean {r:.1}, {f} failed, {:.1} ms/episode; sigma 0.5 perturbed: {:.1} ms/episode ({:.0} steps/episode), {} of 12 failed",
            1e3 * dt / 36.0,
            1e3 * dt2 / 12.0,
            f64::from(steps) / 12.0,
            out.iter().filter(|o| o.failed).count()
        );
    }
}

// ------------------------------------------------------------------------------------------
// sweep

fn cmd_sweep(a: &Args) {
    let method = get_s(a, "method", "guided-meta-es-tam");
    let init = get_s(a, "init", "zeros");
    let sigmas: Vec<f64> = get_s(a, "sigmas", "0.05,0.1,0.2,0.5,1,2")
        .split(',')
        .map(|x| x.parse().unwrap())
        .collect();
    let dirs: u32 = get(a, "dirs", 8);
    let dir = out_dir(a);
    let mut s = Setup::new();
    let p = probe(&s, &method, &init);
    // 3 faults (buses 3, 8, 26) x 4 operating points.
    let fixed: Vec<usize> = (0..4)
        .flat_map(|op| [0, 4, 8].map(|f| op * 9 + f))
        .collect();
    let id = Normalizer::identity(s.obs);
    let (j0, f0, _) = evaluate(&mut s, &p, &p.theta.clone(), &id, &fixed);
    let mut f = csv(
        &dir.join("sweep.csv"),
        "method,init,sigma,directions,scenarios,j0,j0_failed,mean_perturbed,frac_failed,frac_fail_flip,frac_pairs_differ,mean_abs_dr_episode,mean_abs_dc_episode,mean_abs_dr_m12,sd_within_scenario,sign_consistency,cliff_share_episode,wall_s",
        true,
    );
    for &sigma in &sigmas {
        let t = Instant::now();
        let norm = warm_normalizer(&mut s, &p, sigma);
        let ctx = context(&p, &p.theta, sigma, &norm);
        let mut tasks = Vec::new();
        for d in 0..dirs {
            for sign in [1.0, -1.0] {
                for &sc in &fixed {
                    tasks.push(task(&p, Some((d, sign)), sc, false));
                }
            }
        }
        let out = run(&mut s, &p, &ctx, &tasks);
        let m = fixed.len();
        let at = |d: usize, sign: usize, k: usize| &out[(2 * d + sign) * m + k];
        let all_r: Vec<f64> = out.iter().map(|o| o.reward).collect();
        let frac_failed = out.iter().filter(|o| o.failed).count() as f64 / out.len() as f64;
        let mut dr_ep = Vec::new();
        let mut dc_ep = Vec::new();
        let mut dcliff_ep = Vec::new();
        let mut flips = 0usize;
        let mut differ = 0usize;
        let mut dr_m = Vec::new();
        let mut consistency = Vec::new();
        for d in 0..dirs as usize {
            let mut drs = Vec::new();
            for k in 0..m {
                let (p_, n_) = (at(d, 0, k), at(d, 1, k));
                let dr = p_.reward - n_.reward;
                let df = f64::from(u8::from(p_.failed)) - f64::from(u8::from(n_.failed));
                dr_ep.push(dr);
                dcliff_ep.push(FAILURE * df);
                dc_ep.push(dr - FAILURE * df);
                if p_.failed != n_.failed {
                    flips += 1;
                }
                if dr.abs() > 1e-6 {
                    differ += 1;
                }
                drs.push(dr);
            }
            let md = mean(&drs);
            dr_m.push(md);
            let nz: Vec<&f64> = drs.iter().filter(|x| x.abs() > 1e-6).collect();
            if md.abs() > 1e-6 && !nz.is_empty() {
                consistency.push(
                    nz.iter().filter(|x| x.signum() == md.signum()).count() as f64
                        / nz.len() as f64,
                );
            }
        }
        let mut sd_within = Vec::new();
        for k in 0..m {
            let rs: Vec<f64> = (0..dirs as usize)
                .flat_map(|d| [at(d, 0, k).reward, at(d, 1, k).reward])
                .collect();
            sd_within.push(sd(&rs));
        }
        let var = |x: &[f64]| sd(x).powi(2);
        let cliff_share = if var(&dr_ep) > 0.0 {
            var(&dcliff_ep) / var(&dr_ep)
        } else {
            f64::NAN
        };
        let abs_mean = |x: &[f64]| mean(&x.iter().map(|v| v.abs()).collect::<Vec<_>>());
        let wall = t.elapsed().as_secs_f64();
        writeln!(
            f,
            "{method},{init},{sigma},{dirs},{m},{j0:.1},{f0},{:.1},{frac_failed:.4},{:.4},{:.4},{:.1},{:.1},{:.1},{:.1},{:.3},{:.3},{wall:.1}",
            mean(&all_r),
            flips as f64 / (dirs as usize * m) as f64,
            differ as f64 / (dirs as usize * m) as f64,
            abs_mean(&dr_ep),
            abs_mean(&dc_ep),
            abs_mean(&dr_m),
            mean(&sd_within),
            mean(&consistency),
            cliff_share,
        )
        .unwrap();
        f.flush().unwrap();
        eprintln!(
            "{method} {init} sigma {sigma}: J0 {j0:.0} ({f0} failed of 12), perturbed mean {:.0}, failed {:.2}, flips {:.2}, differ {:.2}, |dr| {:.0}, |dr m12| {:.0}, cliff share {cliff_share:.2}, {wall:.0} s",
            mean(&all_r),
            frac_failed,
            flips as f64 / (dirs as usize * m) as f64,
            differ as f64 / (dirs as usize * m) as f64,
            abs_mean(&dr_ep),
            abs_mean(&dr_m)
        );
    }
}

// ------------------------------------------------------------------------------------------
// signal

/// The rewards of a pool of directions on every scenario.
struct Pool {
    /// `r[d][sign][s]` (sign 0: +, 1: -).
    r: Vec<[Vec<f64>; 2]>,
    /// Failure flags, same layout.
    f: Vec<[Vec<bool>; 2]>,
}

/// Estimator weights `w_d` of directions `ds` on scenarios `ss` (so that `g = sum w_d eps_d`,
/// up to the step size), with the per-direction means as the trainer computes them.
fn weights(pool: &Pool, ds: &[usize], ss: &[usize], kind: &str, sigma: f64) -> Vec<f64> {
    let m = ss.len() as f64;
    let n = ds.len();
    let ranked = kind.starts_with("ranks");
    // Per-direction means over the scenarios: raw rewards, or per-scenario centered ranks
    // over the 2N rollouts of the scenario (what `train --shaping ranks` feeds the trainer).
    let (rp, rn): (Vec<f64>, Vec<f64>) = if ranked {
        let mut rk = vec![[0.0f64; 2]; n];
        for &s in ss {
            let mut v: Vec<(f64, usize)> = Vec::new();
            for i in 0..n {
                v.push((pool.r[ds[i]][0][s], 2 * i));
                v.push((pool.r[ds[i]][1][s], 2 * i + 1));
            }
            v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let den = (v.len() - 1) as f64;
            for (rank, &(_, k)) in v.iter().enumerate() {
                rk[k / 2][k % 2] += (rank as f64 / den - 0.5) / m;
            }
        }
        (
            rk.iter().map(|x| x[0]).collect(),
            rk.iter().map(|x| x[1]).collect(),
        )
    } else {
        (
            ds.iter()
                .map(|&d| ss.iter().map(|&s| pool.r[d][0][s]).sum::<f64>() / m)
                .collect(),
            ds.iter()
                .map(|&d| ss.iter().map(|&s| pool.r[d][1][s]).sum::<f64>() / m)
                .collect(),
        )
    };
    match kind {
        // Plain antithetic ES (= guided ES at iteration 0): all directions.
        "es" | "ranks" => (0..n)
            .map(|i| (rp[i] - rn[i]) / (2.0 * n as f64 * sigma))
            .collect(),
        // ARS V2-t with b = N/2 (= guided meta ES at iteration 0 up to 1/sigma).
        "ars" | "ranks-ars" => {
            let b = (n / 2).max(1);
            let mut idx: Vec<usize> = (0..n).collect();
            idx.sort_by(|&i, &j| {
                rp[j]
                    .max(rn[j])
                    .total_cmp(&rp[i].max(rn[i]))
                    .then(i.cmp(&j))
            });
            let kept = &idx[..b];
            let used: Vec<f64> = kept.iter().flat_map(|&i| [rp[i], rn[i]]).collect();
            let sr = sd(&used);
            let norm = if sr > 0.0 { sr } else { 1.0 };
            let mut w = vec![0.0; n];
            for &i in kept {
                w[i] = (rp[i] - rn[i]) / (b as f64 * norm);
            }
            w
        }
        _ => panic!("estimator {kind}"),
    }
}

/// `a^T G b` over index sets.
fn quad(g: &[Vec<f64>], da: &[usize], wa: &[f64], db: &[usize], wb: &[f64]) -> f64 {
    let mut acc = 0.0;
    for (i, &x) in da.iter().enumerate() {
        for (j, &y) in db.iter().enumerate() {
            acc += wa[i] * g[x][y] * wb[j];
        }
    }
    acc
}

fn cosine(g: &[Vec<f64>], da: &[usize], wa: &[f64], db: &[usize], wb: &[f64]) -> f64 {
    let num = quad(g, da, wa, db, wb);
    let den = (quad(g, da, wa, da, wa) * quad(g, db, wb, db, wb)).sqrt();
    if den > 0.0 {
        num / den
    } else {
        f64::NAN
    }
}

fn cmd_signal(a: &Args) {
    let method = get_s(a, "method", "guided-meta-es-tam");
    let init = get_s(a, "init", "zeros");
    let sigma: f64 = get(a, "sigma", 0.5);
    let k: usize = get(a, "dirs", 64);
    let step: f64 = get(a, "step", 0.05);
    let repeats: usize = get(a, "update-repeats", 6);
    let tag = format!("{method}-{init}-s{sigma}");
    let dir = out_dir(a);
    let mut s = Setup::new();
    let p = probe(&s, &method, &init);
    let n_sc = s.scenarios.len();
    let all: Vec<usize> = (0..n_sc).collect();
    let t0 = Instant::now();
    let norm = warm_normalizer(&mut s, &p, sigma);
    let (j0, f0, r0) = evaluate(&mut s, &p, &p.theta.clone(), &norm, &all);
    // The pool.
    let ctx = context(&p, &p.theta, sigma, &norm);
    let mut tasks = Vec::new();
    for d in 0..k as u32 {
        for sign in [1.0, -1.0] {
            for &sc in &all {
                tasks.push(task(&p, Some((d, sign)), sc, false));
            }
        }
    }
    let out = run(&mut s, &p, &ctx, &tasks);
    let mut pool = Pool {
        r: Vec::new(),
        f: Vec::new(),
    };
    {
        let mut raw = csv(
            &dir.join(format!("signal-raw-{tag}.csv")),
            "direction,sign,scenario,reward,failed,steps,shed_mw",
            false,
        );
        for d in 0..k {
            let mut rr = [Vec::new(), Vec::new()];
            let mut ff = [Vec::new(), Vec::new()];
            for sign in 0..2 {
                for sc in 0..n_sc {
                    let o = &out[(2 * d + sign) * n_sc + sc];
                    rr[sign].push(o.reward);
                    ff[sign].push(o.failed);
                    writeln!(
                        raw,
                        "{d},{},{},{:.3},{},{},{:.1}",
                        if sign == 0 { 1 } else { -1 },
                        s.scenarios[sc].id,
                        o.reward,
                        u8::from(o.failed),
                        o.steps,
                        o.shed_mw
                    )
                    .unwrap();
                }
            }
            pool.r.push(rr);
            pool.f.push(ff);
        }
    }
    let pool_s = t0.elapsed().as_secs_f64();
    eprintln!("{tag}: J0 {j0:.1} ({f0} failed); pool of {k} directions x 36 in {pool_s:.0} s");

    // Gram matrices of the pool's perturbations: whole vector and the output-bias block.
    let n = p.shape.n_params();
    let outputs = p.shape.actions + p.shape.criteria;
    let mut eps = vec![vec![0.0; n]; k];
    for (d, e) in eps.iter_mut().enumerate() {
        perturbation_in_basis(DIAG_SEED, 0, d as u32, &[], 0, 1.0, e);
    }
    let gram = |lo: usize, hi: usize| -> Vec<Vec<f64>> {
        (0..k)
            .map(|i| {
                (0..k)
                    .map(|j| {
                        eps[i][lo..hi]
                            .iter()
                            .zip(&eps[j][lo..hi])
                            .map(|(x, y)| x * y)
                            .sum()
                    })
                    .collect()
            })
            .collect()
    };
    let g_all = gram(0, n);
    let g_b2 = gram(n - outputs, n);

    // Cosines between independent estimates.
    let mut fc = csv(
        &dir.join("signal-cosine.csv"),
        "method,init,sigma,pool,estimator,N,m,scenarios,block,draws,mean_cos,sd_cos,ideal_linear_cos",
        true,
    );
    let draws = 300;
    let mut rng = noise::stream(DIAG_SEED, Domain::Scenarios, 7, 0);
    let mut sum_lines = Vec::new();
    for &nn in &[8usize, 16, 32] {
        if 2 * nn > k {
            continue;
        }
        for &m in &[4usize, 12, 36] {
            for mode in ["independent", "same", "same-directions"] {
                for est in ["es", "ars", "ranks", "ranks-ars"] {
                    let mut cos_all = Vec::new();
                    let mut cos_b2 = Vec::new();
                    for _ in 0..draws {
                        let mut perm: Vec<usize> = (0..k).collect();
                        shuffle(&mut rng, &mut perm);
                        let da = perm[..nn].to_vec();
                        let db = if mode == "same-directions" {
                            da.clone()
                        } else {
                            perm[nn..2 * nn].to_vec()
                        };
                        let sa = draw(&mut rng, n_sc, m);
                        let sb = if mode == "same" {
                            sa.clone()
                        } else {
                            draw(&mut rng, n_sc, m)
                        };
                        if mode == "same-directions" && m == 36 {
                            continue;
                        }
                        let wa = weights(&pool, &da, &sa, est, sigma);
                        let wb = weights(&pool, &db, &sb, est, sigma);
                        let c = cosine(&g_all, &da, &wa, &db, &wb);
                        let cb = cosine(&g_b2, &da, &wa, &db, &wb);
                        if c.is_finite() {
                            cos_all.push(c);
                        }
                        if cb.is_finite() {
                            cos_b2.push(cb);
                        }
                    }
                    if cos_all.is_empty() {
                        continue;
                    }
                    for (block, v, dim) in [("all", &cos_all, n), ("output-bias", &cos_b2, outputs)]
                    {
                        // A linear objective with its gradient in `dim` coordinates, estimated
                        // with N isotropic directions: E cos = N / (N + dim + 1) (two disjoint
                        // direction sets); the same directions give 1.
                        let ideal = if mode == "same-directions" {
                            1.0
                        } else {
                            nn as f64 / (nn + dim + 1) as f64
                        };
                        writeln!(
                            fc,
                            "{method},{init},{sigma},{k},{est},{nn},{m},{mode},{block},{},{:.5},{:.5},{ideal:.5}",
                            v.len(),
                            mean(v),
                            sd(v)
                        )
                        .unwrap();
                        if nn == 16 && est == "ars" {
                            sum_lines.push(format!(
                                "  N 16 m {m:2} {mode:16} {block:12} cos {:+.4} +- {:.4} (linear ideal {ideal:.4})",
                                mean(v),
                                sd(v)
                            ));
                        }
                    }
                }
            }
        }
    }
    for l in &sum_lines {
        eprintln!("{l}");
    }

    // Consistency of r+ - r- across scenarios: correlation over directions between the means
    // on two disjoint scenario sets of size m.
    let mut fk = csv(
        &dir.join("signal-consistency.csv"),
        "method,init,sigma,pool,m,draws,mean_corr,sd_corr",
        true,
    );
    for &m in &[1usize, 4, 12, 18] {
        let mut cs = Vec::new();
        for _ in 0..200 {
            let both = draw(&mut rng, n_sc, 2 * m);
            let (sa, sb) = both.split_at(m);
            let da: Vec<f64> = (0..k)
                .map(|d| {
                    sa.iter()
                        .map(|&x| pool.r[d][0][x] - pool.r[d][1][x])
                        .sum::<f64>()
                })
                .collect();
            let db: Vec<f64> = (0..k)
                .map(|d| {
                    sb.iter()
                        .map(|&x| pool.r[d][0][x] - pool.r[d][1][x])
                        .sum::<f64>()
                })
                .collect();
            let c = corr(&da, &db);
            if c.is_finite() {
                cs.push(c);
            }
        }
        writeln!(
            fk,
            "{method},{init},{sigma},{k},{m},{},{:.4},{:.4}",
            cs.len(),
            mean(&cs),
            sd(&cs)
        )
        .unwrap();
        eprintln!(
            "  r+ - r- consistency across disjoint scenario sets, m {m}: corr {:+.3} +- {:.3}",
            mean(&cs),
            sd(&cs)
        );
    }

    // The cliff: failures and the share of direction-to-direction variance of r+ - r- (N 16,
    // m 4, within a draw) that the failure penalty carries.
    let mut fl = csv(
        &dir.join("signal-cliff.csv"),
        "method,init,sigma,pool,j0,j0_failed,frac_failed,frac_failed_plus,frac_failed_minus,frac_fail_flip,frac_pairs_differ,N,m,draws,var_dr,share_continuous,share_cliff,share_cov,frac_draws_with_flip,mean_abs_dr_episode,mean_abs_dr_no_flip",
        true,
    );
    let tot = (k * n_sc) as f64;
    let fails = |sg: usize| -> f64 {
        (0..k)
            .map(|d| pool.f[d][sg].iter().filter(|&&x| x).count())
            .sum::<usize>() as f64
            / tot
    };
    let mut flips = 0usize;
    let mut differ = 0usize;
    let mut abs_dr = Vec::new();
    let mut abs_dr_nf = Vec::new();
    for d in 0..k {
        for x in 0..n_sc {
            let dr = pool.r[d][0][x] - pool.r[d][1][x];
            abs_dr.push(dr.abs());
            if pool.f[d][0][x] != pool.f[d][1][x] {
                flips += 1;
            } else {
                abs_dr_nf.push(dr.abs());
            }
            if dr.abs() > 1e-6 {
                differ += 1;
            }
        }
    }
    for &(nn, m) in &[(16usize, 4usize), (16, 12), (16, 36)] {
        let (mut vd, mut vc, mut vf, mut cv, mut with_flip) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new(), 0usize);
        let nd = 300;
        for _ in 0..nd {
            let mut perm: Vec<usize> = (0..k).collect();
            shuffle(&mut rng, &mut perm);
            let ds = &perm[..nn];
            let ss = draw(&mut rng, n_sc, m);
            let mut dr = Vec::new();
            let mut dcl = Vec::new();
            let mut dco = Vec::new();
            for &d in ds {
                let mut r = 0.0;
                let mut fl_ = 0.0;
                for &x in &ss {
                    r += pool.r[d][0][x] - pool.r[d][1][x];
                    fl_ += FAILURE
                        * (f64::from(u8::from(pool.f[d][0][x]))
                            - f64::from(u8::from(pool.f[d][1][x])));
                }
                dr.push(r / m as f64);
                dcl.push(fl_ / m as f64);
                dco.push((r - fl_) / m as f64);
            }
            if dcl.iter().any(|x| *x != 0.0) {
                with_flip += 1;
            }
            let v = sd(&dr).powi(2);
            let (mc, mf) = (mean(&dco), mean(&dcl));
            let c = dco
                .iter()
                .zip(&dcl)
                .map(|(x, y)| (x - mc) * (y - mf))
                .sum::<f64>()
                / nn as f64;
            vd.push(v);
            vc.push(sd(&dco).powi(2));
            vf.push(sd(&dcl).powi(2));
            cv.push(2.0 * c);
        }
        let v = mean(&vd);
        writeln!(
            fl,
            "{method},{init},{sigma},{k},{j0:.1},{f0},{:.4},{:.4},{:.4},{:.4},{:.4},{nn},{m},{nd},{v:.1},{:.4},{:.4},{:.4},{:.3},{:.1},{:.1}",
            (fails(0) + fails(1)) / 2.0,
            fails(0),
            fails(1),
            flips as f64 / tot,
            differ as f64 / tot,
            mean(&vc) / v,
            mean(&vf) / v,
            mean(&cv) / v,
            with_flip as f64 / nd as f64,
            mean(&abs_dr),
            mean(&abs_dr_nf),
        )
        .unwrap();
        eprintln!(
            "  cliff N {nn} m {m}: failed {:.3} of rollouts, flips {:.3} of pairs; var(dr) shares: continuous {:.2}, cliff {:.2}, cov {:.2}; draws with a flip {:.2}",
            (fails(0) + fails(1)) / 2.0,
            flips as f64 / tot,
            mean(&vc) / v,
            mean(&vf) / v,
            mean(&cv) / v,
            with_flip as f64 / nd as f64
        );
    }

    // The update test.
    let mut fu = csv(
        &dir.join("signal-update.csv"),
        "method,init,sigma,pool,j0,j0_failed,estimate,repeat,scale,step_norm,j_plus,failed_plus,j_minus,failed_minus,half_difference",
        true,
    );
    let meta = method.starts_with("guided-meta");
    let to_vec = |ds: &[usize], w: &[f64]| -> Vec<f64> {
        let mut g = vec![0.0; n];
        for (i, &d) in ds.iter().enumerate() {
            for (gi, e) in g.iter_mut().zip(&eps[d]) {
                *gi += w[i] * e;
            }
        }
        g
    };
    let norm2 = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let mut typical = Vec::new();
    let mut tests: Vec<(String, usize, f64, Vec<f64>)> = Vec::new();
    for r in 0..repeats {
        let mut perm: Vec<usize> = (0..k).collect();
        shuffle(&mut rng, &mut perm);
        let ds = perm[..16].to_vec();
        let ss = draw(&mut rng, n_sc, 4);
        // The optimizer's own step: ARS eta/(b sigma_R) sum dr eps; guided meta ES also /sigma.
        let w: Vec<f64> = weights(&pool, &ds, &ss, "ars", sigma)
            .iter()
            .map(|x| step * x / if meta { sigma } else { 1.0 })
            .collect();
        let g = to_vec(&ds, &w);
        typical.push(norm2(&g));
        for scale in [1.0, 10.0] {
            tests.push((
                "n16-m4".into(),
                r,
                scale,
                g.iter().map(|x| x * scale).collect(),
            ));
        }
    }
    // The full pool on all scenarios, scaled to the typical step's norm.
    let ds: Vec<usize> = (0..k).collect();
    let w = weights(&pool, &ds, &all, "ars", sigma);
    let gf = to_vec(&ds, &w);
    let target = mean(&typical);
    let nf = norm2(&gf);
    for scale in [1.0, 10.0, 30.0] {
        tests.push((
            "pool-m36".into(),
            0,
            scale,
            gf.iter().map(|x| x * scale * target / nf).collect(),
        ));
    }
    for (name, r, scale, g) in &tests {
        let plus: Vec<f64> = p.theta.iter().zip(g).map(|(t, x)| t + x).collect();
        let minus: Vec<f64> = p.theta.iter().zip(g).map(|(t, x)| t - x).collect();
        let (jp, fp, _) = evaluate(&mut s, &p, &plus, &norm, &all);
        let (jm, fm, _) = evaluate(&mut s, &p, &minus, &norm, &all);
        writeln!(
            fu,
            "{method},{init},{sigma},{k},{j0:.1},{f0},{name},{r},{scale},{:.3},{jp:.1},{fp},{jm:.1},{fm},{:.1}",
            norm2(g),
            (jp - jm) / 2.0
        )
        .unwrap();
        fu.flush().unwrap();
        eprintln!(
            "  update {name} #{r} x{scale}: |step| {:.2}: J+ {jp:.1} ({fp} failed), J- {jm:.1} ({fm} failed), J0 {j0:.1}",
            norm2(g)
        );
    }
    let _ = r0;
    eprintln!("{tag}: {:.0} s in all", t0.elapsed().as_secs_f64());
}

// ------------------------------------------------------------------------------------------
// update (offline, from a signal pool)

fn load_pool(path: &Path, scenarios: &[FaultScenario]) -> Pool {
    let text = std::fs::read_to_string(path).unwrap();
    let idx: HashMap<&str, usize> = scenarios
        .iter()
        .enumerate()
        .map(|(i, s)| (s.id.as_str(), i))
        .collect();
    let mut rows: Vec<(usize, usize, usize, f64, bool)> = Vec::new();
    for line in text.lines().skip(1) {
        let c: Vec<&str> = line.split(',').collect();
        let d: usize = c[0].parse().unwrap();
        let sg = if c[1] == "1" { 0 } else { 1 };
        rows.push((d, sg, idx[c[2]], c[3].parse().unwrap(), c[4] == "1"));
    }
    let k = rows.iter().map(|r| r.0).max().unwrap() + 1;
    let n_sc = scenarios.len();
    let mut pool = Pool {
        r: (0..k).map(|_| [vec![0.0; n_sc], vec![0.0; n_sc]]).collect(),
        f: (0..k)
            .map(|_| [vec![false; n_sc], vec![false; n_sc]])
            .collect(),
    };
    for (d, sg, sc, r, f) in rows {
        pool.r[d][sg][sc] = r;
        pool.f[d][sg][sc] = f;
    }
    pool
}

fn cmd_update(a: &Args) {
    let method = get_s(a, "method", "guided-meta-es-tam");
    let init = get_s(a, "init", "zeros");
    let sigma: f64 = get(a, "sigma", 0.5);
    let step: f64 = get(a, "step", 0.05);
    let repeats: usize = get(a, "repeats", 8);
    let nn: usize = get(a, "N", 16);
    let m: usize = get(a, "m", 4);
    let ests: Vec<String> = get_s(a, "estimators", "ars,ranks-ars")
        .split(',')
        .map(String::from)
        .collect();
    let scales: Vec<f64> = get_s(a, "scales", "1")
        .split(',')
        .map(|x| x.parse().unwrap())
        .collect();
    let tag = format!("{method}-{init}-s{sigma}");
    let dir = out_dir(a);
    let mut s = Setup::new();
    let p = probe(&s, &method, &init);
    let pool = load_pool(&dir.join(format!("signal-raw-{tag}.csv")), &s.scenarios);
    let k = pool.r.len();
    let n_sc = s.scenarios.len();
    let all: Vec<usize> = (0..n_sc).collect();
    let norm = warm_normalizer(&mut s, &p, sigma);
    let (j0, f0, _) = evaluate(&mut s, &p, &p.theta.clone(), &norm, &all);
    let n = p.shape.n_params();
    let meta = method.starts_with("guided-meta");
    let mut eps = vec![vec![0.0; n]; k];
    for (d, e) in eps.iter_mut().enumerate() {
        perturbation_in_basis(DIAG_SEED, 0, d as u32, &[], 0, 1.0, e);
    }
    let norm2 = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let mut fu = csv(
        &dir.join("update.csv"),
        "method,init,sigma,pool,j0,j0_failed,estimator,N,m,repeat,scale,step_norm,j_plus,failed_plus,j_minus,failed_minus,half_difference,gain_plus",
        true,
    );
    let mut rng = noise::stream(DIAG_SEED, Domain::Scenarios, 11, 0);
    for r in 0..repeats {
        let mut perm: Vec<usize> = (0..k).collect();
        shuffle(&mut rng, &mut perm);
        let ds = perm[..nn].to_vec();
        let ss = draw(&mut rng, n_sc, m);
        for est in &ests {
            let mut w = weights(&pool, &ds, &ss, est, sigma);
            if est.ends_with("ars") {
                // The optimizer's own step: eta/(b sigma_R) sum dr eps (guided meta ES: /sigma).
                w.iter_mut()
                    .for_each(|x| *x *= step / if meta { sigma } else { 1.0 });
            } else {
                w.iter_mut().for_each(|x| *x *= step);
            }
            let mut g = vec![0.0; n];
            for (i, &d) in ds.iter().enumerate() {
                for (gi, e) in g.iter_mut().zip(&eps[d]) {
                    *gi += w[i] * e;
                }
            }
            for &scale in &scales {
                let plus: Vec<f64> = p.theta.iter().zip(&g).map(|(t, x)| t + scale * x).collect();
                let minus: Vec<f64> = p.theta.iter().zip(&g).map(|(t, x)| t - scale * x).collect();
                let (jp, fp, _) = evaluate(&mut s, &p, &plus, &norm, &all);
                let (jm, fm, _) = evaluate(&mut s, &p, &minus, &norm, &all);
                writeln!(
                    fu,
                    "{method},{init},{sigma},{k},{j0:.1},{f0},{est},{nn},{m},{r},{scale},{:.3},{jp:.1},{fp},{jm:.1},{fm},{:.1},{:.1}",
                    scale * norm2(&g),
                    (jp - jm) / 2.0,
                    jp - j0
                )
                .unwrap();
                fu.flush().unwrap();
                eprintln!(
                    "{tag} {est} #{r} x{scale}: |step| {:.2}: J+ {jp:.1} ({fp}), J- {jm:.1} ({fm}), J0 {j0:.1} ({f0})",
                    scale * norm2(&g)
                );
            }
        }
    }
}

// ------------------------------------------------------------------------------------------
// train

fn cmd_train(a: &Args) {
    let method = get_s(a, "method", "ars");
    let init = get_s(a, "init", "zeros");
    let sigma: f64 = get(a, "sigma", 0.5);
    let step: f64 = get(a, "step", 0.05);
    let dirs: u32 = get(a, "dirs", 16);
    let top: u32 = get(a, "top", dirs / 2);
    let m: usize = get(a, "m", 4);
    let iterations: u64 = get(a, "iterations", 30);
    let eval_every: u64 = get(a, "eval-every", 5);
    let decay: f64 = get(a, "decay", 0.998);
    let seed: u64 = get(a, "seed", 1);
    let shaping = get_s(a, "shaping", "raw");
    let cliff: f64 = get(a, "cliff", 10000.0);
    let tag = get_s(
        a,
        "tag",
        &format!("{method}-{init}-s{sigma}-e{step}-n{dirs}-m{m}-{shaping}"),
    );
    let dir = out_dir(a);
    let mut s = Setup::new();
    let c = config(
        &method, &init, sigma, step, dirs, top, m, iterations, eval_every, decay, seed,
    );
    let mut tr = Trainer::new(c, s.obs, s.act, s.index.clone(), s.scenarios.clone(), 1).unwrap();
    let mut f = csv(
        &dir.join("train.csv"),
        "tag,method,init,sigma,step,directions,top,m,shaping,cliff,decay,seed,iteration,episodes,wall_s,eval_reward,eval_failed,batch_mean_reward,step_norm",
        true,
    );
    let t0 = Instant::now();
    let envs = std::slice::from_mut(&mut s.env);
    while let Some(batch) = tr.next_batch() {
        let mut out = tr.run_local(envs, &batch).unwrap();
        let directions = batch.tasks.iter().all(|t| t.perturbation.is_some());
        let raw_mean = mean(&out.iter().map(|o| o.reward).collect::<Vec<_>>());
        if directions {
            for o in out.iter_mut() {
                if o.failed {
                    o.reward += -FAILURE - cliff;
                }
            }
            if shaping == "ranks" {
                let mut by_sc: HashMap<usize, Vec<usize>> = HashMap::new();
                for (i, t) in batch.tasks.iter().enumerate() {
                    by_sc.entry(t.scenario).or_default().push(i);
                }
                for idx in by_sc.values() {
                    let mut v: Vec<(f64, usize)> =
                        idx.iter().map(|&i| (out[i].reward, i)).collect();
                    v.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                    let den = (v.len().max(2) - 1) as f64;
                    for (rank, &(_, i)) in v.iter().enumerate() {
                        out[i].reward = rank as f64 / den - 0.5;
                    }
                }
            }
        }
        let progress = tr.complete(&out).unwrap();
        let (it, ev, fa, norm) = match progress {
            Some(Progress::Start {
                eval_reward,
                eval_failed,
                ..
            }) => (0, Some(eval_reward), Some(eval_failed), 0.0),
            Some(Progress::Iteration(mt)) => (
                mt.iteration,
                mt.eval_reward,
                mt.eval_failed,
                mt.update.step_norm,
            ),
            None => continue,
        };
        let _ = directions;
        writeln!(
            f,
            "{tag},{method},{init},{sigma},{step},{dirs},{top},{m},{shaping},{cliff},{decay},{seed},{it},{},{:.1},{},{},{:.1},{norm:.4}",
            tr.checkpoint.episodes,
            t0.elapsed().as_secs_f64(),
            ev.map_or(String::new(), |x| format!("{x:.1}")),
            fa.map_or(String::new(), |x| x.to_string()),
            raw_mean,
        )
        .unwrap();
        f.flush().unwrap();
        if let Some(e) = ev {
            eprintln!(
                "{tag} it {it}: eval {e:.1} ({} failed), {} episodes, {:.0} s, |step| {norm:.3}",
                fa.unwrap(),
                tr.checkpoint.episodes,
                t0.elapsed().as_secs_f64()
            );
        }
    }
}

fn main() {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    let Some(cmd) = argv.first().cloned() else {
        eprintln!("usage: learning_diagnosis time|sweep|signal|train [--key value ...]");
        std::process::exit(2);
    };
    let a = parse_args(&argv[1..]);
    match cmd.as_str() {
        "time" => cmd_time(&a),
        "sweep" => cmd_sweep(&a),
        "signal" => cmd_signal(&a),
        "train" => cmd_train(&a),
        "update" => cmd_update(&a),
        _ => panic!("unknown subcommand {cmd}"),
    }
}
