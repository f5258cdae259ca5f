//! The LSTM + fully connected policy of the paper (its hyper-parameter table: LSTM 32, FC 32),
//! on one flat parameter vector.
//!
//! Input `x` = the normalized observation followed by the latent vector. Per control step:
//!
//! ```text
//! [i, f, g, o] = W [x; h] + b          (4H rows; W row-major, H = LSTM size)
//! c = sigmoid(f) * c + sigmoid(i) * tanh(g),   h = sigmoid(o) * tanh(c)
//! y = tanh(W1 h + b1)                   (F = FC size)
//! z = W2 y + b2                         (A actions, then C criteria)
//! action = tanh(z[..A]) in [-1, 1],  criterion_j = lo_j + (hi_j - lo_j) sigmoid(z[A + j])
//! ```
//!
//! Parameters are `f64`: the policy is small (28,779 parameters at the defaults), a step costs
//! microseconds either way, and `f64` keeps every process's arithmetic on the same bits without
//! care. Layout: `W`, `b`, `W1`, `b1`, `W2`, `b2`, each row-major. The reference code's LSTM had
//! no biases; these have them (zero-initialized, so a zero vector is the same function).

use serde::{Deserialize, Serialize};

/// The paper's bounds of the five criteria of the trainable mask: `Vth1`, `Vth2`, `Vth3` (pu),
/// `t1`, `t2` (s after clearing).
pub const CRITERION_BOUNDS: [(f64, f64); 5] = [
    (0.7, 0.85),
    (0.85, 0.92),
    (0.92, 0.96),
    (0.25, 0.4),
    (0.4, 0.6),
];

/// Sizes of a policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyShape {
    /// Observation length.
    pub observation: usize,
    /// Latent length (0: none).
    pub latent: usize,
    /// LSTM hidden size.
    pub lstm: usize,
    /// Fully connected layer size.
    pub fc: usize,
    /// Actions.
    pub actions: usize,
    /// Criterion outputs (5 for the trainable mask, else 0).
    pub criteria: usize,
}

impl PolicyShape {
    /// The paper's policy for the 300-bus environment: 154 observations, latent 16, LSTM 32,
    /// FC 32, 46 actions, 5 criteria.
    pub const PAPER: PolicyShape = PolicyShape {
        observation: 154,
        latent: 16,
        lstm: 32,
        fc: 32,
        actions: 46,
        criteria: 5,
    };

    fn input(&self) -> usize {
        self.observation + self.latent
    }

    fn outputs(&self) -> usize {
        self.actions + self.criteria
    }

    /// Number of parameters.
    pub fn n_params(&self) -> usize {
        let (x, h, f, o) = (self.input(), self.lstm, self.fc, self.outputs());
        4 * h * (x + h) + 4 * h + f * h + f + o * f + o
    }
}

/// The recurrent state and scratch of one running policy (one per rollout; reused across
/// episodes, so a step allocates nothing).
#[derive(Debug, Clone)]
pub struct PolicyState {
    h: Vec<f64>,
    c: Vec<f64>,
    xh: Vec<f64>,
    gates: Vec<f64>,
    y: Vec<f64>,
    z: Vec<f64>,
}

impl PolicyState {
    /// A zero state for `shape`.
    pub fn new(shape: &PolicyShape) -> PolicyState {
        PolicyState {
            h: vec![0.0; shape.lstm],
            c: vec![0.0; shape.lstm],
            xh: vec![0.0; shape.input() + shape.lstm],
            gates: vec![0.0; 4 * shape.lstm],
            y: vec![0.0; shape.fc],
            z: vec![0.0; shape.outputs()],
        }
    }

    /// Back to the zero state (start of an episode).
    pub fn reset(&mut self) {
        self.h.iter_mut().for_each(|v| *v = 0.0);
        self.c.iter_mut().for_each(|v| *v = 0.0);
    }
}

#[inline]
fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

/// `out = W x + b` for a row-major `W` of `out.len()` rows.
#[inline]
fn affine(w: &[f64], b: &[f64], x: &[f64], out: &mut [f64]) {
    let n = x.len();
    for (r, o) in out.iter_mut().enumerate() {
        let row = &w[r * n..(r + 1) * n];
        let mut acc = b[r];
        for (wi, xi) in row.iter().zip(x) {
            acc += wi * xi;
        }
        *o = acc;
    }
}

/// The policy function for a shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct LstmPolicy {
    /// Sizes.
    pub shape: PolicyShape,
}

impl LstmPolicy {
    /// A policy of this shape.
    pub fn new(shape: PolicyShape) -> LstmPolicy {
        LstmPolicy { shape }
    }

    /// One step: reads the normalized observation and the latent, advances `state`, writes the
    /// actions (in `[-1, 1]`) and the criteria (inside [`CRITERION_BOUNDS`]).
    ///
    /// # Panics
    /// Slices of the wrong length.
    pub fn step(
        &self,
        params: &[f64],
        obs: &[f64],
        latent: &[f64],
        state: &mut PolicyState,
        actions: &mut [f64],
        criteria: &mut [f64],
    ) {
        let s = &self.shape;
        assert_eq!(params.len(), s.n_params(), "parameter vector length");
        assert_eq!(obs.len(), s.observation, "observation length");
        assert_eq!(latent.len(), s.latent, "latent length");
        assert_eq!(actions.len(), s.actions, "action length");
        assert_eq!(criteria.len(), s.criteria, "criteria length");
        let (x, h, f, o) = (s.input(), s.lstm, s.fc, s.outputs());
        let mut at = 0;
        let mut take = |len: usize| {
            let part = &params[at..at + len];
            at += len;
            part
        };
        let w = take(4 * h * (x + h));
        let b = take(4 * h);
        let w1 = take(f * h);
        let b1 = take(f);
        let w2 = take(o * f);
        let b2 = take(o);

        state.xh[..s.observation].copy_from_slice(obs);
        state.xh[s.observation..x].copy_from_slice(latent);
        state.xh[x..].copy_from_slice(&state.h);
        affine(w, b, &state.xh, &mut state.gates);
        for j in 0..h {
            let i_g = sigmoid(state.gates[j]);
            let f_g = sigmoid(state.gates[h + j]);
            let g_g = state.gates[2 * h + j].tanh();
            let o_g = sigmoid(state.gates[3 * h + j]);
            state.c[j] = f_g * state.c[j] + i_g * g_g;
            state.h[j] = o_g * state.c[j].tanh();
        }
        affine(w1, b1, &state.h, &mut state.y);
        state.y.iter_mut().for_each(|v| *v = v.tanh());
        affine(w2, b2, &state.y, &mut state.z);
        for (a, z) in actions.iter_mut().zip(&state.z[..s.actions]) {
            *a = z.tanh();
        }
        for (k, (c, z)) in criteria.iter_mut().zip(&state.z[s.actions..]).enumerate() {
            let (lo, hi) = CRITERION_BOUNDS[k.min(CRITERION_BOUNDS.len() - 1)];
            *c = lo + (hi - lo) * sigmoid(*z);
        }
    }

    /// Index range of the action output biases in the parameter vector (to start a policy
    /// at "shed nothing").
    pub fn action_bias_range(&self) -> std::ops::Range<usize> {
        let n = self.shape.n_params();
        let o = self.shape.outputs();
        n - o..n - o + self.shape.actions
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> PolicyShape {
        PolicyShape {
            observation: 2,
            latent: 1,
            lstm: 2,
            fc: 2,
            actions: 1,
            criteria: 1,
        }
    }

    #[test]
    fn parameter_count() {
        // 4*32*(170+32) + 4*32 + 32*32 + 32 + 51*32 + 51
        assert_eq!(
            PolicyShape::PAPER.n_params(),
            25856 + 128 + 1024 + 32 + 1632 + 51
        );
        assert_eq!(tiny().n_params(), 4 * 2 * 5 + 8 + 4 + 2 + 4 + 2);
    }

    #[test]
    fn zero_parameters_give_zero_actions_and_mid_criteria() {
        let p = LstmPolicy::new(PolicyShape::PAPER);
        let params = vec![0.0; p.shape.n_params()];
        let mut st = PolicyState::new(&p.shape);
        let mut a = vec![9.0; 46];
        let mut c = vec![9.0; 5];
        p.step(&params, &[0.3; 154], &[0.1; 16], &mut st, &mut a, &mut c);
        assert!(a.iter().all(|x| *x == 0.0));
        for (k, v) in c.iter().enumerate() {
            let (lo, hi) = CRITERION_BOUNDS[k];
            assert!((v - (lo + hi) / 2.0).abs() < 1e-15);
        }
    }

    #[test]
    fn one_step_by_hand() {
        // Only the input gate and cell weights on x0, and W1, W2 identity-like.
        let p = LstmPolicy::new(tiny());
        let s = p.shape;
        let mut w = vec![0.0; s.n_params()];
        let xh = 5; // x (3) + h (2)
                    // Gate rows: i0, i1, f0, f1, g0, g1, o0, o1. Set i0 = 1*x0, g0 = 1*x0, o0 bias 0.
        w[0] = 1.0; // i0 <- x0 (row 0)
        w[4 * xh] = 1.0; // g0 <- x0
        let off_w1 = 4 * 2 * xh + 8;
        w[off_w1] = 1.0; // y0 <- h0
        let off_w2 = off_w1 + 4 + 2;
        w[off_w2] = 1.0; // z0 <- y0
        let mut st = PolicyState::new(&s);
        let (mut a, mut c) = ([0.0], [0.0]);
        p.step(&w, &[0.5, 0.0], &[0.0], &mut st, &mut a, &mut c);
        // c0 = sigmoid(0.5) tanh(0.5) = 0.622459 * 0.462117 = 0.287649;
        // h0 = sigmoid(0) tanh(c0) = 0.5 * 0.279970 = 0.139985;
        // y0 = tanh(h0) = 0.139078; action = tanh(y0) = 0.138188.
        assert!((st.c[0] - 0.287649).abs() < 1e-6, "{}", st.c[0]);
        assert!((st.h[0] - 0.139985).abs() < 1e-6, "{}", st.h[0]);
        assert!((a[0] - 0.138188).abs() < 1e-6, "{}", a[0]);
        // The criterion (bounds of Vth1) sits at the middle: z1 = 0.
        assert!((c[0] - 0.775).abs() < 1e-12);
        // The state carries over: a second step differs.
        let first = a[0];
        p.step(&w, &[0.5, 0.0], &[0.0], &mut st, &mut a, &mut c);
        assert!(a[0] > first);
    }
}
