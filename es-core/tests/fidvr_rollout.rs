//! A learned policy on the FIDVR environment: the trainable mask never lets a bus shed while
//! its voltage meets the policy's own criterion, nor on the faulted snapshot at the clearing
//! time, and rollouts repeat bit for bit.

use es_core::mask::{threshold, MaskKind};
use es_core::noise::{fill_normal, Domain};
use es_core::rollout::{rollout, RolloutBuffers, RolloutSpec};
use es_core::{LstmPolicy, Normalizer, PolicyShape, RunningStat};
use sim_core::env::{EnvConfig, FidvrEnv};
use sim_core::scenario::FaultScenario;

#[test]
fn the_trainable_mask_never_sheds_above_the_criterion() {
    let mut config = EnvConfig::builtin("rlgc").unwrap();
    config.operating_points = vec!["pf1".into()];
    let mut env = FidvrEnv::new(&config).unwrap();
    let info = env.info().clone();
    let index: Vec<usize> = info
        .action_observation_index
        .iter()
        .map(|i| i.expect("observed"))
        .collect();
    let policy = LstmPolicy::new(PolicyShape::PAPER);
    // Random weights: a policy that wants to shed somewhere most of the time.
    let mut params = vec![0.0; policy.shape.n_params()];
    fill_normal(5, Domain::Init, 0, 0, &mut params);
    params.iter_mut().for_each(|p| *p *= 0.3);
    // Normalize around the nominal voltage so the inputs matter.
    let mut norm = Normalizer::identity(154);
    norm.mean[..108].iter_mut().for_each(|m| *m = 1.0);
    norm.inv_std[..108].iter_mut().for_each(|s| *s = 10.0);
    let latent = vec![0.1; 16];
    let spec = RolloutSpec {
        policy: &policy,
        params: &params,
        normalizer: &norm,
        latent: &latent,
        mask: MaskKind::Trainable,
        action_voltage_index: &index,
        max_steps: 0,
    };
    let mut buffers = RolloutBuffers::new(&policy);
    let scenario = FaultScenario::by_id("train/pf1/bus3").unwrap();
    let mut violations = 0;
    let mut shed_total = 0.0;
    let mut masked_requests = 0;
    let mut at_clearing = 0;
    let mut stats = RunningStat::new(154);
    let result = rollout(
        &mut env,
        &scenario,
        &spec,
        &mut buffers,
        Some(&mut stats),
        |view| {
            let level = threshold(view.criteria, view.dt_after_clearing);
            for (j, shed) in view.info.shed_mw.iter().enumerate() {
                let allowed = level.is_some_and(|l| view.voltages[j] < l);
                if !allowed {
                    if *shed != 0.0 {
                        violations += 1;
                    }
                    if view.actions[j] == 1.0 {
                        masked_requests += 1;
                    }
                }
                shed_total += shed;
            }
            // Before the fault the mask vetoes everything: no shedding, no pre-fault penalty.
            if view.dt_after_clearing < -1e-9 {
                assert!(view.actions.iter().all(|a| *a == 1.0));
                assert_eq!(view.reward, 0.0);
            }
            // At the clearing time (1.1 s, a control step's start) the observation is the
            // faulted grid, which every bus is below any criterion of: still nothing sheds.
            if view.dt_after_clearing.abs() < 1e-9 {
                at_clearing += 1;
                assert!(view.actions.iter().all(|a| *a == 1.0));
                assert!(view.info.shed_mw.iter().all(|s| *s == 0.0));
            }
            // The criteria stay inside the paper's bounds.
            for (c, (lo, hi)) in view.criteria.iter().zip(es_core::policy::CRITERION_BOUNDS) {
                assert!(*c >= lo && *c <= hi);
            }
        },
    )
    .unwrap();
    assert_eq!(violations, 0);
    assert!(
        shed_total > 0.0,
        "the policy shed somewhere (the test is not vacuous)"
    );
    assert!(masked_requests > 0);
    assert_eq!(
        at_clearing, 1,
        "the fault clears on a control step's boundary"
    );
    assert_eq!(stats.n as usize, result.steps, "one observation per step");
    // The same rollout again: the same bits.
    let mut buffers2 = RolloutBuffers::new(&policy);
    let again = rollout(&mut env, &scenario, &spec, &mut buffers2, None, |_| {}).unwrap();
    assert_eq!(again.reward.to_bits(), result.reward.to_bits());
}
