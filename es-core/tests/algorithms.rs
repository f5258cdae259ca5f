//! The ES family on analytic objectives: gradient estimates, the guided subspace's benefit,
//! determinism and checkpoint resumption.

use es_core::noise::{fill_normal, Domain};
use es_core::{Method, Optimizer, OptimizerConfig};

/// f(x) = -|x - t|^2.
fn f(x: &[f64], t: &[f64]) -> f64 {
    -x.iter().zip(t).map(|(a, b)| (a - b).powi(2)).sum::<f64>()
}

fn target(n: usize) -> Vec<f64> {
    let mut t = vec![0.0; n];
    fill_normal(99, Domain::Init, 0, 0, &mut t);
    t
}

/// One iteration: evaluate both signs of every direction, tell.
fn iterate(opt: &mut Optimizer, t: &[f64]) {
    let ask = opt.ask();
    let mut x = vec![0.0; t.len()];
    let rewards: Vec<(f64, f64)> = (0..ask.directions)
        .map(|d| {
            opt.perturbed(d, 1.0, &mut x);
            let p = f(&x, t);
            opt.perturbed(d, -1.0, &mut x);
            (p, f(&x, t))
        })
        .collect();
    opt.tell(&rewards);
}

fn cosine(a: &[f64], b: &[f64]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na: f64 = a.iter().map(|x| x * x).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|x| x * x).sum::<f64>().sqrt();
    dot / (na * nb)
}

#[test]
fn the_es_gradient_points_along_the_true_gradient() {
    // With antithetic pairs on a quadratic, f(x + s e) - f(x - s e) = 2 s e.grad exactly, so the
    // estimate is (1/N) sum e e^T grad: its component along grad is ~1 and the other n - 1
    // components are ~N(0, 1/N) each, so cos ~ 1/sqrt(1 + (n - 1)/N) = 0.913 for n = 200,
    // N = 1000, with a spread of about 0.005.
    let (n, big_n) = (200, 1000);
    let t = target(n);
    let x0 = vec![0.0; n];
    let grad: Vec<f64> = x0.iter().zip(&t).map(|(x, tt)| -2.0 * (x - tt)).collect();
    let mut opt = Optimizer::new(
        OptimizerConfig {
            method: Method::Es,
            directions: big_n,
            sigma: 0.01,
            step_size: 1.0,
            seed: 5,
            ..Default::default()
        },
        x0.clone(),
    )
    .unwrap();
    iterate(&mut opt, &t);
    let g: Vec<f64> = opt.params().iter().zip(&x0).map(|(a, b)| a - b).collect();
    let expected = 1.0 / (1.0 + (n as f64 - 1.0) / big_n as f64).sqrt();
    let c = cosine(&g, &grad);
    println!("cosine {c:.4} (expected {expected:.4})");
    assert!(
        c > expected - 0.03 && c < expected + 0.03,
        "cosine {c}, expected {expected}"
    );
    // Its length is the true gradient's (E[e e^T] = I), within the same spread.
    let ratio = g.iter().map(|x| x * x).sum::<f64>().sqrt()
        / grad.iter().map(|x| x * x).sum::<f64>().sqrt();
    assert!(
        (ratio - 1.0 / expected).abs() < 0.06,
        "length ratio {ratio}"
    );
}

/// Evaluations until the loss falls to a quarter of its start, or `None` within the budget.
fn evaluations_to_target(method: Method, step: f64, surrogate_noise: f64) -> Option<usize> {
    let n = 500;
    let t = target(n);
    let mut opt = Optimizer::new(
        OptimizerConfig {
            method,
            directions: 1,
            top_directions: 1,
            sigma: 0.01,
            step_size: step,
            alpha: 0.5,
            subspace: 1,
            beta: 1.0,
            seed: 11,
            ..Default::default()
        },
        vec![0.0; n],
    )
    .unwrap();
    let start = -f(opt.params(), &t);
    let mut noise = vec![0.0; n];
    for it in 0..3000u64 {
        if method == Method::GuidedEs {
            // A biased, noisy surrogate: the true gradient plus noise of the same norm
            // (cosine about 0.7), as in the guided ES paper's demonstration.
            let grad: Vec<f64> = opt
                .params()
                .iter()
                .zip(&t)
                .map(|(x, tt)| -2.0 * (x - tt))
                .collect();
            let gn = grad.iter().map(|x| x * x).sum::<f64>().sqrt();
            fill_normal(3, Domain::Latent, it, 0, &mut noise);
            let nn = noise.iter().map(|x| x * x).sum::<f64>().sqrt();
            let s: Vec<f64> = grad
                .iter()
                .zip(&noise)
                .map(|(g, e)| g + surrogate_noise * gn * e / nn)
                .collect();
            opt.add_surrogate(&s);
        }
        iterate(&mut opt, &t);
        if -f(opt.params(), &t) < 0.25 * start {
            return Some(2 * (it as usize + 1));
        }
    }
    None
}

#[test]
fn guided_es_with_a_correlated_surrogate_needs_far_fewer_evaluations() {
    // Each method at its best step size on the same grid (steps around the optimum
    // 1 / (2 (n + 2)) of one-pair ES on this quadratic).
    let grid = [0.25, 0.5, 1.0, 2.0].map(|k| k / (2.0 * 502.0));
    let best = |m: Method| {
        grid.iter()
            .filter_map(|&s| evaluations_to_target(m, s, 1.0))
            .min()
    };
    let es = best(Method::Es).expect("ES reaches the target");
    let guided = best(Method::GuidedEs).expect("guided ES reaches the target");
    println!("evaluations to a quarter of the loss (n = 500): ES {es}, guided ES {guided}");
    assert!(
        (guided as f64) < 0.5 * es as f64,
        "guided {guided} evaluations, ES {es}"
    );
}

#[test]
fn the_same_seed_gives_the_same_bits_and_a_checkpoint_resumes_exactly() {
    let n = 300;
    let t = target(n);
    let config = OptimizerConfig {
        method: Method::GuidedMetaEs,
        directions: 16,
        top_directions: 8,
        sigma: 0.05,
        step_size: 0.002,
        subspace: 4,
        seed: 21,
        ..Default::default()
    };
    let run = |iters: usize| {
        let mut o = Optimizer::new(config.clone(), vec![0.0; n]).unwrap();
        for _ in 0..iters {
            iterate(&mut o, &t);
        }
        o
    };
    let a = run(6);
    let b = run(6);
    assert_eq!(
        a.params().iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
        b.params().iter().map(|x| x.to_bits()).collect::<Vec<_>>()
    );
    // Checkpoint after 3 iterations, resume, continue.
    let mut c = run(3);
    let saved = serde_json::to_string(&c).unwrap();
    let mut resumed: Optimizer = serde_json::from_str(&saved).unwrap();
    for _ in 0..3 {
        iterate(&mut c, &t);
        iterate(&mut resumed, &t);
    }
    assert!(c == resumed, "the resumed optimizer's state differs");
    assert_eq!(
        resumed
            .params()
            .iter()
            .map(|x| x.to_bits())
            .collect::<Vec<_>>(),
        a.params().iter().map(|x| x.to_bits()).collect::<Vec<_>>()
    );
    // The decay of Algorithm 3 applied: sigma = 0.05 * 0.998^6.
    assert!((resumed.ask().sigma - 0.05 * 0.998f64.powi(6)).abs() < 1e-15);
    // And it made progress.
    assert!(f(a.params(), &t) > f(&vec![0.0; n], &t));
}

#[test]
fn ars_keeps_the_top_directions_and_normalizes_by_their_spread() {
    // Two directions; only the better one (by max of its pair) is kept with b = 1.
    let n = 4;
    let mut opt = Optimizer::new(
        OptimizerConfig {
            method: Method::Ars,
            directions: 2,
            top_directions: 1,
            sigma: 0.1,
            step_size: 1.0,
            seed: 1,
            ..Default::default()
        },
        vec![0.0; n],
    )
    .unwrap();
    let mut e1 = vec![0.0; n];
    opt.perturbation(1, &mut e1);
    let report = opt.tell(&[(0.0, 1.0), (5.0, 3.0)]);
    assert_eq!(report.directions_used, 1);
    // theta = (5 - 3) / (1 * std{5, 3}) e1 = 2 / 1 e1.
    for (p, e) in opt.params().iter().zip(&e1) {
        assert!((p - 2.0 * e).abs() < 1e-12);
    }
}

#[test]
fn a_published_version_rebuilds_the_optimizers_perturbations_bit_for_bit() {
    // What a remote worker computes from the published context equals what the optimizer
    // computes itself, guided basis included, after a trip through serialization.
    let n = 300;
    let config = OptimizerConfig {
        method: Method::GuidedMetaEs,
        directions: 6,
        top_directions: 3,
        subspace: 3,
        seed: 11,
        ..Default::default()
    };
    let mut opt = Optimizer::new(config, vec![0.25; n]).unwrap();
    let mut g = vec![0.0; n];
    for k in 0..3 {
        fill_normal(5, Domain::Perturbation, 99, k, &mut g);
        opt.add_surrogate(&g);
    }
    opt.tell(&[
        (1.0, 0.0),
        (0.5, 0.2),
        (0.1, 0.3),
        (0.0, 0.9),
        (0.2, 0.2),
        (0.7, 0.1),
    ]);
    let ctx = opt.context(es_core::Normalizer::identity(4));
    assert!(ctx.basis_k > 0, "guided");
    let json = serde_json::to_string(&ctx).unwrap();
    let ctx: es_core::work::VersionContext = serde_json::from_str(&json).unwrap();
    ctx.check(n, 4).unwrap();
    let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
    for d in 0..6 {
        for sign in [1.0, -1.0] {
            opt.perturbed(d, sign, &mut a);
            ctx.perturbed(d, sign, &mut b);
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()));
        }
    }
    assert!(ctx.check(n + 1, 4).is_err());
}
