//! IEEEG1: IEEE type 1 speed-governing model, PSS/E's form, for a single machine (IBUS2 = 0:
//! the low-pressure outputs K2, K4, K6, K8 drive no second machine and are not simulated).
//!
//! ```text
//! speed signal  s = K (1 + s T2)/(1 + s T1) dw          (T1 = 0: s = K dw)
//! valve rate    r = clamp((P0 - s - xv)/T3, UC, UO)
//! valve         dxv/dt = r,   PMIN <= xv <= PMAX (non-windup)
//! stages        T4 dx4/dt = xv - x4,  T5 dx5/dt = x4 - x5,  T6 dx6/dt = x5 - x6,  T7 dx7/dt = x6 - x7
//! PMECH = K1 x4 + K3 x5 + K5 x6 + K7 x7
//! ```
//! A stage with a zero time constant passes its input through.

use super::InitIssue;
use crate::case::dyr::Ieeeg1 as Ieeeg1Data;

const XS: usize = 0;
const XV: usize = 1;
const X4: usize = 2;
/// Number of states.
pub const N_STATES: usize = 6;

/// An IEEEG1 governor.
#[derive(Debug, Clone)]
pub struct Ieeeg1 {
    /// DYR parameters.
    pub data: Ieeeg1Data,
    /// Load reference (valve position at the operating point).
    pub p0: f64,
}

impl Ieeeg1 {
    /// Validates the data (a second machine, IBUS2 != 0, is refused).
    ///
    /// # Errors
    /// The offending parameter.
    pub fn new(data: &Ieeeg1Data, icons: [i64; 2]) -> Result<Ieeeg1, String> {
        if icons[0] != 0 {
            return Err(format!(
                "cross-compound units (IBUS2 = {}) are not supported",
                icons[0]
            ));
        }
        if !(data.t3 > 0.0) {
            return Err(format!("T3 must be positive, got {}", data.t3));
        }
        if data.t1 < 0.0 || data.t4 < 0.0 || data.t5 < 0.0 || data.t6 < 0.0 || data.t7 < 0.0 {
            return Err("time constants must not be negative".into());
        }
        if data.k1 + data.k3 + data.k5 + data.k7 == 0.0 {
            return Err("K1 + K3 + K5 + K7 must not be zero".into());
        }
        Ok(Ieeeg1 {
            data: data.clone(),
            p0: 0.0,
        })
    }

    /// Initializes for mechanical power `pm`.
    /// With `relax`, a valve limit that the initial position violates moves to it.
    pub fn initialize(&mut self, pm: f64, relax: bool) -> ([f64; N_STATES], Option<InitIssue>) {
        let d = &mut self.data;
        let xv = pm / (d.k1 + d.k3 + d.k5 + d.k7);
        self.p0 = xv;
        let issue = super::check_initial_limit(
            "IEEEG1",
            "valve position",
            xv,
            ("PMIN", &mut d.pmin),
            ("PMAX", &mut d.pmax),
            relax,
        );
        ([0.0, xv, xv, xv, xv, xv], issue)
    }

    fn stages(&self, x: &[f64]) -> [f64; 4] {
        // Outputs of the four stages (a zero time constant passes its input through).
        let d = &self.data;
        let mut out = [0.0; 4];
        let mut input = x[XV];
        for (k, t) in [d.t4, d.t5, d.t6, d.t7].into_iter().enumerate() {
            out[k] = if t > 0.0 { x[X4 + k] } else { input };
            input = out[k];
        }
        out
    }

    /// Mechanical power.
    #[inline]
    pub fn pm(&self, x: &[f64], _dw: f64) -> f64 {
        let d = &self.data;
        let s = self.stages(x);
        d.k1 * s[0] + d.k3 * s[1] + d.k5 * s[2] + d.k7 * s[3]
    }

    /// Derivatives.
    #[inline]
    pub fn derivatives(&self, x: &[f64], dw: f64, dx: &mut [f64]) {
        let d = &self.data;
        let signal = if d.t1 > 0.0 {
            dx[XS] = (dw - x[XS]) / d.t1;
            d.k * (x[XS] + d.t2 / d.t1 * (dw - x[XS]))
        } else {
            dx[XS] = 0.0;
            d.k * dw
        };
        let rate = ((self.p0 - signal - x[XV]) / d.t3).clamp(d.uc, d.uo);
        dx[XV] = super::non_windup(x[XV], rate, d.pmin, d.pmax);
        let s = self.stages(x);
        let mut input = x[XV];
        for (k, t) in [d.t4, d.t5, d.t6, d.t7].into_iter().enumerate() {
            dx[X4 + k] = if t > 0.0 {
                (input - x[X4 + k]) / t
            } else {
                0.0
            };
            input = s[k];
        }
    }

    /// The limited state: its index, lower and upper limit (the valve position).
    #[inline(always)]
    pub fn limit(&self) -> (usize, f64, f64) {
        (XV, self.data.pmin, self.data.pmax)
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

    fn data() -> Ieeeg1Data {
        // 39-bus record: K 20, T1 0, T2 0, T3 .1, Uo .1, Uc -.5, PMAX 10, PMIN .4, T4 .32,
        // K1 .27, K2 0, T5 10, K3 0, K4 0, T6 .13, K5 .25, K6 0, T7 .12, K7 .48, K8 0.
        Ieeeg1Data {
            k: 20.0,
            t1: 0.0,
            t2: 0.0,
            t3: 0.1,
            uo: 0.1,
            uc: -0.5,
            pmax: 10.0,
            pmin: 0.4,
            t4: 0.32,
            k1: 0.27,
            k2: 0.0,
            t5: 10.0,
            k3: 0.0,
            k4: 0.0,
            t6: 0.13,
            k5: 0.25,
            k6: 0.0,
            t7: 0.12,
            k7: 0.48,
            k8: 0.0,
        }
    }

    #[test]
    fn equilibrium_droop_and_rate_limit() {
        let mut g = Ieeeg1::new(&data(), [0, 0]).unwrap();
        let (x, issue) = g.initialize(0.8, false);
        assert!(issue.is_none());
        assert!((g.pm(&x, 0.0) - 0.8).abs() < 1e-12);
        let mut dx = [0.0; N_STATES];
        g.derivatives(&x, 0.0, &mut dx);
        assert!(dx.iter().all(|v| v.abs() < 1e-12));
        // 1e-3 overspeed: (0 - 20e-3)/0.1 = -0.2 pu/s, inside the closing rate limit -0.5.
        g.derivatives(&x, 1e-3, &mut dx);
        assert!((dx[XV] + 0.2).abs() < 1e-12);
        // 0.1 overspeed hits the closing limit.
        g.derivatives(&x, 0.1, &mut dx);
        assert_eq!(dx[XV], -0.5);
        assert!(Ieeeg1::new(&data(), [33, 1]).is_err());
    }
}
