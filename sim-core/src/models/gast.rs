//! GAST: gas turbine-governor, PSS/E's form (machine base).
//!
//! ```text
//! u  = min(Pref - dw/R, AT + KT (AT - x3))        (load limit through the exhaust lag)
//! T1 dx1/dt = u - x1,   VMIN <= x1 <= VMAX (non-windup)
//! T2 dx2/dt = x1 - x2
//! T3 dx3/dt = x2 - x3
//! PMECH = x2 - DTURB dw
//! ```

use super::InitIssue;
use crate::case::dyr::Gast as GastData;

const X1: usize = 0;
const X2: usize = 1;
const X3: usize = 2;
/// Number of states.
pub const N_STATES: usize = 3;

/// A GAST governor.
#[derive(Debug, Clone)]
pub struct Gast {
    /// DYR parameters.
    pub data: GastData,
    /// Load reference.
    pub pref: f64,
}

impl Gast {
    /// Validates the data.
    ///
    /// # Errors
    /// The offending parameter.
    pub fn new(data: &GastData) -> Result<Gast, String> {
        if !(data.r > 0.0 && data.t1 > 0.0 && data.t2 > 0.0 && data.t3 > 0.0) {
            return Err(format!(
                "need R, T1, T2, T3 > 0 (R {}, T1 {}, T2 {}, T3 {})",
                data.r, data.t1, data.t2, data.t3
            ));
        }
        Ok(Gast {
            data: data.clone(),
            pref: 0.0,
        })
    }

    /// Initializes for mechanical power `pm`.
    /// With `relax`, a fuel limit or a load limit AT that the initial output violates moves
    /// to it.
    pub fn initialize(&mut self, pm: f64, relax: bool) -> ([f64; N_STATES], Option<InitIssue>) {
        let d = &mut self.data;
        self.pref = pm;
        let mut issue = super::check_initial_limit(
            "GAST",
            "fuel",
            pm,
            ("VMIN", &mut d.vmin),
            ("VMAX", &mut d.vmax),
            relax,
        );
        // The load limit bounds the output from above only.
        let mut no_floor = f64::NEG_INFINITY;
        if let Some(at) = super::check_initial_limit(
            "GAST",
            "power",
            pm,
            ("", &mut no_floor),
            ("AT", &mut d.at),
            relax,
        ) {
            issue = Some(at);
        }
        ([pm, pm, pm], issue)
    }

    /// Mechanical power.
    #[inline]
    pub fn pm(&self, x: &[f64], dw: f64) -> f64 {
        x[X2] - self.data.dturb * dw
    }

    /// Derivatives.
    #[inline]
    pub fn derivatives(&self, x: &[f64], dw: f64, dx: &mut [f64]) {
        let d = &self.data;
        let u = (self.pref - dw / d.r).min(d.at + d.kt * (d.at - x[X3]));
        let d1 = (u - x[X1]) / d.t1;
        dx[X1] = super::non_windup(x[X1], d1, d.vmin, d.vmax);
        dx[X2] = (x[X1] - x[X2]) / d.t2;
        dx[X3] = (x[X2] - x[X3]) / d.t3;
    }

    /// The limited state: its index, lower and upper limit (the fuel valve).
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
    fn equilibrium_and_load_limit() {
        // 39-bus record: R .05, T1 .4, T2 .1, T3 3, AT .9, KT 2, VMAX .9, VMIN .31, DTURB 0.
        let mut g = Gast::new(&GastData {
            r: 0.05,
            t1: 0.4,
            t2: 0.1,
            t3: 3.0,
            at: 0.9,
            kt: 2.0,
            vmax: 0.9,
            vmin: 0.31,
            dturb: 0.0,
        })
        .unwrap();
        let (x, issue) = g.initialize(0.6, false);
        assert!(issue.is_none());
        let mut dx = [0.0; N_STATES];
        g.derivatives(&x, 0.0, &mut dx);
        assert!(dx.iter().all(|v| v.abs() < 1e-12));
        // Underspeed of 0.02 asks for 0.6 + 0.4 = 1.0, but the load limit allows
        // AT + KT (AT - 0.6) = 1.5, and the fuel rises at (1.0 - 0.6) / T1 = 1 pu/s.
        g.derivatives(&x, -0.02, &mut dx);
        assert!((dx[0] - 1.0).abs() < 1e-12, "{dx:?}");
    }
}
