//! TGOV1: the steam turbine-governor, PSS/E's form (machine base).
//!
//! ```text
//! T1 dx1/dt = Pref - dw/R - x1        VMIN <= x1 <= VMAX, non-windup
//! T3 dx2/dt = x1 - x2
//! Pm = x2 + (T2/T3)(x1 - x2) - Dt dw
//! ```

use super::InitIssue;
use crate::case::dyr::Tgov1 as Tgov1Data;

/// Valve state.
pub const X1: usize = 0;
/// Lead-lag state.
pub const X2: usize = 1;
/// Number of states.
pub const N_STATES: usize = 2;

/// A TGOV1 governor.
#[derive(Debug, Clone)]
pub struct Tgov1 {
    /// DYR parameters.
    pub data: Tgov1Data,
    /// Load reference, set at initialization.
    pub pref: f64,
    /// `T2/T3`, `1/R`, `1/T1`, `1/T3`: multiplications in the derivatives, which run twice
    /// per step.
    t2_over_t3: f64,
    inv_r: f64,
    inv_t1: f64,
    inv_t3: f64,
}

impl Tgov1 {
    /// Validates the data.
    ///
    /// # Errors
    /// The offending parameter.
    pub fn new(data: &Tgov1Data) -> Result<Tgov1, String> {
        if !(data.r > 0.0) {
            return Err(format!("R must be positive, got {}", data.r));
        }
        if !(data.t1 > 0.0 && data.t3 > 0.0) {
            return Err(format!(
                "T1 and T3 must be positive, got {} and {}",
                data.t1, data.t3
            ));
        }
        if data.vmax < data.vmin {
            return Err(format!(
                "VMAX ({}) is below VMIN ({})",
                data.vmax, data.vmin
            ));
        }
        Ok(Tgov1 {
            data: data.clone(),
            pref: 0.0,
            t2_over_t3: data.t2 / data.t3,
            inv_r: 1.0 / data.r,
            inv_t1: 1.0 / data.t1,
            inv_t3: 1.0 / data.t3,
        })
    }

    /// Initializes for mechanical power `pm` (machine base). Returns the states and whether
    /// `pm` lies outside the valve limits.
    /// With `relax`, a valve limit that the initial position violates moves to it.
    pub fn initialize(&mut self, pm: f64, relax: bool) -> ([f64; N_STATES], Option<InitIssue>) {
        self.pref = pm;
        let d = &mut self.data;
        let issue = super::check_initial_limit(
            "TGOV1",
            "valve position",
            pm,
            ("VMIN", &mut d.vmin),
            ("VMAX", &mut d.vmax),
            relax,
        );
        ([pm, pm], issue)
    }

    /// Mechanical power for the states and speed deviation.
    #[inline(always)]
    pub fn pm(&self, x: &[f64], dw: f64) -> f64 {
        let d = &self.data;
        x[X2] + self.t2_over_t3 * (x[X1] - x[X2]) - d.dt * dw
    }

    /// Derivatives for speed deviation `dw`.
    #[inline(always)]
    pub fn derivatives(&self, x: &[f64], dw: f64, dx: &mut [f64]) {
        let d = &self.data;
        let dx1 = (self.pref - dw * self.inv_r - x[X1]) * self.inv_t1;
        dx[X1] = super::non_windup(x[X1], dx1, d.vmin, d.vmax);
        dx[X2] = (x[X1] - x[X2]) * self.inv_t3;
    }

    /// The limited state: its index, lower and upper limit (the valve position).
    #[inline(always)]
    pub fn limit(&self) -> (usize, f64, f64) {
        (X1, self.data.vmin, self.data.vmax)
    }

    /// Clamps the limited state after an integration stage.
    #[inline(always)]
    pub fn enforce_limits(&self, x: &mut [f64]) {
        let (k, lo, hi) = self.limit();
        x[k] = x[k].clamp(lo, hi);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn droop_and_lead_lag() {
        // 300-bus data: R .01, T1 .2, VMAX 1.5, VMIN -1.5, T2 2.616, T3 8.72, Dt 0.
        let mut g = Tgov1::new(&Tgov1Data {
            r: 0.01,
            t1: 0.2,
            vmax: 1.5,
            vmin: -1.5,
            t2: 2.616,
            t3: 8.72,
            dt: 0.0,
        })
        .unwrap();
        let (x, issue) = g.initialize(0.8, false);
        assert!(issue.is_none());
        assert_eq!(g.pm(&x, 0.0), 0.8);
        let mut dx = [0.0; 2];
        g.derivatives(&x, 0.0, &mut dx);
        assert_eq!(dx, [0.0, 0.0]);
        // 1e-3 pu overspeed closes the valve at (0.1 pu) / T1 = 0.5 pu/s.
        g.derivatives(&x, 1e-3, &mut dx);
        assert!((dx[X1] + 0.5).abs() < 1e-12);
        // An instantaneous valve step passes T2/T3 = 0.3 of itself at once.
        let y = g.pm(&[0.9, 0.8], 0.0);
        assert!((y - (0.8 + 0.3 * 0.1)).abs() < 1e-12);
    }

    #[test]
    fn a_valve_limit_below_the_initial_position_is_reported_and_optionally_relaxed() {
        let data = Tgov1Data {
            r: 0.05,
            t1: 0.5,
            vmax: 1.0,
            vmin: 0.0,
            t2: 1.0,
            t3: 5.0,
            dt: 0.0,
        };
        // Kept: the report names VMAX with the initial 1.2 and the given 1.0, and the valve
        // is pushed back to 1.0 by the limiter (no equilibrium).
        let mut kept = Tgov1::new(&data).unwrap();
        let (_, issue) = kept.initialize(1.2, false);
        let issue = issue.unwrap();
        assert_eq!(
            (issue.parameter, issue.initial, issue.given, issue.relaxed),
            ("VMAX", 1.2, 1.0, false)
        );
        assert_eq!(kept.limit(), (X1, 0.0, 1.0));
        // Relaxed: VMAX becomes 1.2 and the initial state is an equilibrium inside the limits.
        let mut relaxed = Tgov1::new(&data).unwrap();
        let (mut x, issue) = relaxed.initialize(1.2, true);
        assert!(issue.unwrap().relaxed);
        assert_eq!(relaxed.limit(), (X1, 0.0, 1.2));
        relaxed.enforce_limits(&mut x);
        let mut dx = [1.0; 2];
        relaxed.derivatives(&x, 0.0, &mut dx);
        assert_eq!(dx, [0.0, 0.0]);
        assert_eq!(relaxed.pm(&x, 0.0), 1.2);
    }
}
