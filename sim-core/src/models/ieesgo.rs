//! IEESGO: IEEE standard governor (steam turbine with reheat), PSS/E's form.
//!
//! ```text
//! x1 = K1 (1 + s T2)/(1 + s T1) dw      (lead-lag with gain; T1 = 0: K1 dw)
//! T3 dx2/dt = x1 - x2                   (T3 = 0: x2 = x1)
//! P  = clamp(P0 - x2, PMIN, PMAX)
//! T4 dx4/dt = P - x4,  T5 dx5/dt = x4 - x5,  T6 dx6/dt = x5 - x6
//! PMECH = (1 - K2) x4 + K2 (1 - K3) x5 + K2 K3 x6
//! ```

use super::InitIssue;
use crate::case::dyr::Ieesgo as IeesgoData;

const X1: usize = 0;
const X2: usize = 1;
const X4: usize = 2;
/// Number of states.
pub const N_STATES: usize = 5;

/// An IEESGO governor.
#[derive(Debug, Clone)]
pub struct Ieesgo {
    /// DYR parameters.
    pub data: IeesgoData,
    /// Load reference.
    pub p0: f64,
}

impl Ieesgo {
    /// Validates the data.
    ///
    /// # Errors
    /// The offending parameter.
    pub fn new(data: &IeesgoData) -> Result<Ieesgo, String> {
        let d = data;
        if [d.t1, d.t2, d.t3, d.t4, d.t5, d.t6]
            .iter()
            .any(|t| *t < 0.0)
        {
            return Err("time constants must not be negative".into());
        }
        if d.pmax < d.pmin {
            return Err(format!("PMAX ({}) is below PMIN ({})", d.pmax, d.pmin));
        }
        Ok(Ieesgo {
            data: d.clone(),
            p0: 0.0,
        })
    }

    /// Initializes for mechanical power `pm`.
    /// With `relax`, a power limit that the initial power violates moves to it.
    pub fn initialize(&mut self, pm: f64, relax: bool) -> ([f64; N_STATES], Option<InitIssue>) {
        let d = &mut self.data;
        self.p0 = pm;
        let issue = super::check_initial_limit(
            "IEESGO",
            "power",
            pm,
            ("PMIN", &mut d.pmin),
            ("PMAX", &mut d.pmax),
            relax,
        );
        ([0.0, 0.0, pm, pm, pm], issue)
    }

    fn outputs(&self, x: &[f64], dw: f64) -> (f64, f64, [f64; 3]) {
        let d = &self.data;
        let x1 = if d.t1 > 0.0 {
            d.k1 * (x[X1] + d.t2 / d.t1 * (dw - x[X1]))
        } else {
            d.k1 * dw
        };
        let x2 = if d.t3 > 0.0 { x[X2] } else { x1 };
        let p = (self.p0 - x2).clamp(d.pmin, d.pmax);
        let mut s = [0.0; 3];
        let mut input = p;
        for (k, t) in [d.t4, d.t5, d.t6].into_iter().enumerate() {
            s[k] = if t > 0.0 { x[X4 + k] } else { input };
            input = s[k];
        }
        (x1, p, s)
    }

    /// Mechanical power.
    #[inline]
    pub fn pm(&self, x: &[f64], dw: f64) -> f64 {
        let d = &self.data;
        let (_, _, s) = self.outputs(x, dw);
        (1.0 - d.k2) * s[0] + d.k2 * (1.0 - d.k3) * s[1] + d.k2 * d.k3 * s[2]
    }

    /// Derivatives.
    #[inline]
    pub fn derivatives(&self, x: &[f64], dw: f64, dx: &mut [f64]) {
        let d = &self.data;
        let (x1, p, s) = self.outputs(x, dw);
        dx[X1] = if d.t1 > 0.0 { (dw - x[X1]) / d.t1 } else { 0.0 };
        dx[X2] = if d.t3 > 0.0 { (x1 - x[X2]) / d.t3 } else { 0.0 };
        let mut input = p;
        for (k, t) in [d.t4, d.t5, d.t6].into_iter().enumerate() {
            dx[X4 + k] = if t > 0.0 {
                (input - x[X4 + k]) / t
            } else {
                0.0
            };
            input = s[k];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equilibrium_and_droop() {
        // 39-bus record: T1 0, T2 0, T3 .02, T4 .673, T5 3, T6 .45, K1 14.3, K2 .7, K3 1,
        // PMAX 10, PMIN .5.
        let mut g = Ieesgo::new(&IeesgoData {
            t1: 0.0,
            t2: 0.0,
            t3: 0.02,
            t4: 0.673,
            t5: 3.0,
            t6: 0.45,
            k1: 14.3,
            k2: 0.7,
            k3: 1.0,
            pmax: 10.0,
            pmin: 0.5,
        })
        .unwrap();
        let (x, issue) = g.initialize(0.9, false);
        assert!(issue.is_none());
        assert!((g.pm(&x, 0.0) - 0.9).abs() < 1e-12);
        let mut dx = [0.0; N_STATES];
        g.derivatives(&x, 0.0, &mut dx);
        assert!(dx.iter().all(|v| v.abs() < 1e-12));
        // 1e-3 overspeed drives the T3 stage toward K1 * 1e-3 = 0.0143 at 1/T3.
        g.derivatives(&x, 1e-3, &mut dx);
        assert!((dx[X2] - 0.0143 / 0.02).abs() < 1e-12);
    }
}
