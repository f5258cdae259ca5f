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

/// The rotation `j e^{-j delta}` from network phasors to machine dq axes.
#[inline(always)]
pub fn rotation(delta: f64) -> C64 {
    let (s, c) = delta.sin_cos();
    C64::new(s, c)
}

/// Largest angle step (rad) for which [`rotation_near`] turns a known rotation instead of
/// calling `sin_cos`: with its series the truncation error stays below 1e-17.
pub const ROTATION_STEP_MAX: f64 = 0.05;

/// The rotation for angle `delta`, given the rotation `rot0` for a nearby angle `delta0`: the
/// known rotation turned by `e^{-j (delta - delta0)}`, with sine and cosine of the small step
/// from their series (to the ninth and tenth power, truncation below 1e-17 for steps up to
/// [`ROTATION_STEP_MAX`]), which costs a fraction of `sin_cos`. The integrator's intermediate
/// stage moves rotor angles by `h w_s dw`, a few hundredths of a radian at most, and its
/// result never feeds the next step's rotation, so rounding cannot accumulate. Larger steps
/// fall back to `sin_cos`.
#[inline(always)]
pub fn rotation_near(delta: f64, delta0: f64, rot0: C64) -> C64 {
    let e = delta - delta0;
    if !(e.abs() <= ROTATION_STEP_MAX) {
        return rotation(delta);
    }
    let e2 = e * e;
    // Taylor coefficients 1/3!, 1/5!, ... and 1/2!, 1/4!, ... (constant-folded).
    let sin_e = e
        * (1.0
            - e2 * (1.0 / 6.0 - e2 * (1.0 / 120.0 - e2 * (1.0 / 5040.0 - e2 * (1.0 / 362_880.0)))));
    let cos_e =
        1.0 - e2 * (1.0 / 2.0 - e2 * (1.0 / 24.0 - e2 * (1.0 / 720.0 - e2 * (1.0 / 40_320.0))));
    // rot0 = (sin d0, cos d0): sin(d0 + e) = s cos e + c sin e, cos(d0 + e) = c cos e - s sin e.
    C64::new(
        rot0.re * cos_e + rot0.im * sin_e,
        rot0.im * cos_e - rot0.re * sin_e,
    )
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
    let given = *limit;
    if relax {
        *limit = value;
    }
    Some(InitIssue {
        model,
        parameter: name,
        message,
        initial: value,
        given,
        relaxed: relax,
    })
}

/// The field-voltage bounds of a bus-fed static exciter (the ST1 types): `Ec VRMIN` and
/// `Ec VRMAX - KC Ifd`, for terminal voltage `ec` and field current `ifd`.
#[inline(always)]
pub fn static_field_bounds(ec: f64, ifd: f64, vrmin: f64, vrmax: f64, kc: f64) -> (f64, f64) {
    (ec * vrmin, ec * vrmax - kc * ifd)
}

/// Checks the initial field voltage `efd` of a bus-fed static exciter against its bounds
/// ([`static_field_bounds`]). A violation is reported by model and parameter; with `relax`
/// the violated one of `vrmin` and `vrmax` moves so that the bound is the initial value.
pub fn check_static_field_limit(
    model: &'static str,
    (efd, ec, ifd, kc): (f64, f64, f64, f64),
    vrmin: &mut f64,
    vrmax: &mut f64,
    relax: bool,
) -> Option<InitIssue> {
    let (lo, hi) = static_field_bounds(ec, ifd, *vrmin, *vrmax, kc);
    if !(efd < lo || efd > hi) {
        return None;
    }
    let below = efd < lo;
    let action = if relax {
        "relaxed to the initial value"
    } else {
        "kept as given"
    };
    if relax {
        if below {
            *vrmin = efd / ec;
        } else {
            *vrmax = (efd + kc * ifd) / ec;
        }
    }
    Some(InitIssue {
        model,
        parameter: if below { "VRMIN" } else { "VRMAX" },
        message: format!("initial Efd = {efd:.4} outside [{lo:.4}, {hi:.4}] ({action})"),
        initial: efd,
        given: if below { lo } else { hi },
        relaxed: relax,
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
    /// The initial value of the limited signal.
    pub initial: f64,
    /// The limit as the data give it.
    pub given: f64,
    /// Whether the limit was moved to the initial value.
    pub relaxed: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_static_exciter_limit_relaxes_to_the_initial_field_voltage() {
        // Ec 1, Ifd 2, KC 0.1, VRMIN -5, VRMAX 3: Efd may be -5 to 3 - 0.2 = 2.8.
        let (mut vrmin, mut vrmax) = (-5.0, 3.0);
        let inside = (2.5, 1.0, 2.0, 0.1);
        assert!(check_static_field_limit("T", inside, &mut vrmin, &mut vrmax, true).is_none());
        let above = (3.0, 1.0, 2.0, 0.1);
        let kept = check_static_field_limit("T", above, &mut vrmin, &mut vrmax, false).unwrap();
        assert_eq!(
            (kept.parameter, kept.given, kept.relaxed),
            ("VRMAX", 2.8, false)
        );
        assert_eq!((vrmin, vrmax), (-5.0, 3.0), "kept as given");
        let moved = check_static_field_limit("T", above, &mut vrmin, &mut vrmax, true).unwrap();
        assert!(
            moved.message.contains("outside [-5.0000, 2.8000]"),
            "{}",
            moved.message
        );
        // VRMAX = (3 + 0.1 * 2) / 1 puts the upper bound on Efd = 3.
        assert!((vrmax - 3.2f64).abs() < 1e-15 && vrmin == -5.0);
        // Ec 2 puts the lower bound at -10, so -6 is inside; at Ec 1.2 it is -6 / 1.2 = -5.
        let scaled = (-6.0, 2.0, 0.0, 0.1);
        assert!(check_static_field_limit("T", scaled, &mut vrmin, &mut vrmax, true).is_none());
        let below = (-7.2, 1.2, 0.0, 0.1);
        let low = check_static_field_limit("T", below, &mut vrmin, &mut vrmax, true).unwrap();
        assert!(low.parameter == "VRMIN" && (low.given - -6.0f64).abs() < 1e-12);
        assert!((vrmin - -6.0f64).abs() < 1e-15, "VRMIN = -7.2 / 1.2");
    }

    #[test]
    fn non_windup_holds_only_outward_motion() {
        assert_eq!(non_windup(1.0, 0.5, -1.0, 1.0), 0.0);
        assert_eq!(non_windup(1.0, -0.5, -1.0, 1.0), -0.5);
        assert_eq!(non_windup(-1.0, -0.5, -1.0, 1.0), 0.0);
        assert_eq!(non_windup(0.2, 0.5, -1.0, 1.0), 0.5);
    }

    #[test]
    fn rotation_near_matches_sin_cos() {
        for &d0 in &[0.0, 0.3, -1.2, 2.9, 40.0] {
            let r0 = rotation(d0);
            for &e in &[0.0, 1e-6, -0.004, 0.031, -0.0499, 0.05] {
                let got = rotation_near(d0 + e, d0, r0);
                let want = rotation(d0 + e);
                assert!(
                    (got - want).norm() < 4e-16,
                    "d0 {d0} e {e}: {got} vs {want}"
                );
            }
        }
        // A large step falls back to sin_cos exactly.
        assert_eq!(rotation_near(1.0, 0.5, rotation(0.5)), rotation(1.0));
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
