//! One step of the paper's policy (LSTM 32, FC 32, 154 observations + 16 latent, 46 actions +
//! 5 criteria): normalization, the network, and the trainable mask.

use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use es_core::mask::{apply, MaskKind};
use es_core::noise::{fill_normal, Domain};
use es_core::{LstmPolicy, Normalizer, PolicyShape, PolicyState};

fn policy_step(c: &mut Criterion) {
    let policy = LstmPolicy::new(PolicyShape::PAPER);
    let mut params = vec![0.0; policy.shape.n_params()];
    fill_normal(1, Domain::Init, 0, 0, &mut params);
    let norm = Normalizer::identity(154);
    let obs = vec![0.97; 154];
    let latent = vec![0.1; 16];
    let mut normalized = vec![0.0; 154];
    let mut state = PolicyState::new(&policy.shape);
    let mut actions = vec![0.0; 46];
    let mut criteria = vec![0.0; 5];
    let volts = vec![0.85; 46];
    c.bench_function("policy_step_lstm32_fc32_paper", |b| {
        b.iter(|| {
            norm.apply(black_box(&obs), &mut normalized);
            policy.step(
                &params,
                &normalized,
                &latent,
                &mut state,
                &mut actions,
                &mut criteria,
            );
            apply(MaskKind::Trainable, &criteria, &volts, 0.4, &mut actions);
            black_box(actions[0]);
        })
    });
}

criterion_group!(benches, policy_step);
criterion_main!(benches);
