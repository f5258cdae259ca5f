//! Dynamic device models, one per file: parameters (from the DYR record), states,
//! initialization from the power flow, and the derivative function, each with a hand-checked
//! unit test.
//!
//! Conventions shared by all models:
//! - Per unit on the machine base (`MBASE`) inside a model; the simulator converts currents and
//!   admittances to the system base at the network interface.
//! - The network turns at synchronous speed; `delta` is the rotor angle against it (rad), `dw`
//!   the speed deviation (pu of synchronous speed), `OMEGA_S = 2 pi f` converts.
//! - Machine dq quantities come from network phasors by `X_dq = X j e^{-j delta}` (the q axis
//!   leads the d axis, Sauer and Pai's convention); currents are generator currents (out of the
//!   machine).

pub mod ac_motor;
pub mod esst1a;
pub mod exdc1;
pub mod exst1;
pub mod gast;
pub mod gencls;
pub mod genrou;
pub mod gensal;
pub mod ieeeg1;
pub mod ieeet1;
pub mod ieesgo;
pub mod saturation;
pub mod sexs;
pub mod tgov1;

use num_complex::Complex64 as C64;

/// Network phasor to machine dq: `x j e^{-j delta}`.
#[inline]
pub fn to_dq(x: C64, delta: f64) -> C64 {
    let (s, c) = delta.sin_cos();
    // j e^{-j delta} = sin(delta) + j cos(delta)
    x * C64::new(s, c)
}

/// Machine dq to network phasor: `x (-j) e^{j delta}`.
#[inline]
pub fn from_dq(x: C64, delta: f64) -> C64 {
    let (s, c) = delta.sin_cos();
    // -j e^{j delta} = sin(delta) - j cos(delta)
    x * C64::new(s, -c)
}

/// The derivative of a state with a non-windup limit `[min, max]`: zero while the state sits at
/// a limit and the derivative would push it further out (IEEE 421.5's non-windup lag).
#[inline(always)]
pub fn non_windup(value: f64, derivative: f64, min: f64, max: f64) -> f64 {
    if (value >= max && derivative > 0.0) || (value <= min && derivative < 0.0) {
        0.0
    } else {
        derivative
    }
}

/// A lead-lag `(1 + s tc)/(1 + s tb)` with state `x` and input `u`: its output and `dx/dt`
/// (`tb = 0` passes the input through).
#[inline]
pub fn lead_lag(u: f64, x: f64, tc: f64, tb: f64) -> (f64, f64) {
    if tb > 0.0 {
        (x + tc / tb * (u - x), (u - x) / tb)
    } else {
        (u, 0.0)
    }
}

/// Checks an initial value against a limit pair `[min, max]`. A violation is reported by model
/// and parameter; with `relax` the violated limit moves to the initial value, otherwise the data
/// stay as given.
pub fn check_initial_limit(
    model: &'static str,
    signal: &str,
    value: f64,
    (min_name, min): (&'static str, &mut f64),
    (max_name, max): (&'static str, &mut f64),
    relax: bool,
) -> Option<InitIssue> {
    let (name, limit) = if value < *min {
        (min_name, min)
    } else if value > *max {
        (max_name, max)
    } else {
        return None;
    };
    let action = if relax {
        "relaxed to the initial value"
    } else {
        "kept as given"
    };
    let message = format!(
        "initial {signal} = {value:.4} violates {name} = {} ({action})",
        *limit
    );
    if relax {
        *limit = value;
    }
    Some(InitIssue {
        model,
        parameter: name,
        message,
    })
}

/// A problem found while initializing a model from the power flow.
#[derive(Debug, Clone, PartialEq)]
pub struct InitIssue {
    /// Model name.
    pub model: &'static str,
    /// Parameter concerned.
    pub parameter: &'static str,
    /// What happened.
    pub message: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn non_windup_holds_only_outward_motion() {
        assert_eq!(non_windup(1.0, 0.5, -1.0, 1.0), 0.0);
        assert_eq!(non_windup(1.0, -0.5, -1.0, 1.0), -0.5);
        assert_eq!(non_windup(-1.0, -0.5, -1.0, 1.0), 0.0);
        assert_eq!(non_windup(0.2, 0.5, -1.0, 1.0), 0.5);
    }

    #[test]
    fn dq_round_trip() {
        let x = C64::new(0.3, -1.2);
        let d = 0.7;
        let back = from_dq(to_dq(x, d), d);
        assert!((back - x).norm() < 1e-15);
        // A phasor along the q axis (angle delta) has d = 0, q = |x|.
        let q = to_dq(C64::from_polar(2.0, d), d);
        assert!(q.re.abs() < 1e-15 && (q.im - 2.0).abs() < 1e-15);
    }
}
