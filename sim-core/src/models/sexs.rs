//! SEXS: simplified excitation system.
//!
//! ```text
//! TB dxl/dt = (Vref - Ec) - xl,   y = xl + (TA/TB) ((Vref - Ec) - xl)
//! TE dEfd/dt = K y - Efd,          EMIN <= Efd <= EMAX (non-windup; TE = 0: Efd = K y)
//! ```

use super::InitIssue;
use crate::case::dyr::Sexs as SexsData;

const XL: usize = 0;
const EFD: usize = 1;
/// Number of states.
pub const N_STATES: usize = 2;

/// A SEXS exciter.
#[derive(Debug, Clone)]
pub struct Sexs {
    /// DYR parameters.
    pub data: SexsData,
    /// Voltage reference.
    pub vref: f64,
}

impl Sexs {
    /// Validates the data.
    ///
    /// # Errors
    /// The offending parameter.
    pub fn new(data: &SexsData) -> Result<Sexs, String> {
        if !(data.tb > 0.0) || data.te < 0.0 || data.k == 0.0 {
            return Err(format!(
                "need TB > 0, TE >= 0, K != 0 (TB {}, TE {}, K {})",
                data.tb, data.te, data.k
            ));
        }
        Ok(Sexs {
            data: data.clone(),
            vref: 1.0,
        })
    }

    /// Initializes for terminal voltage `ec` and field voltage `efd`.
    pub fn initialize(
        &mut self,
        ec: f64,
        efd: f64,
        relax: bool,
    ) -> ([f64; N_STATES], Option<InitIssue>) {
        let d = &mut self.data;
        let issue = super::check_initial_limit(
            "SEXS",
            "Efd",
            efd,
            ("EMIN", &mut d.emin),
            ("EMAX", &mut d.emax),
            relax,
        );
        let y = efd / d.k;
        self.vref = ec + y;
        ([y, efd.clamp(d.emin, d.emax)], issue)
    }

    /// Field voltage.
    #[inline]
    pub fn efd(&self, x: &[f64], ec: f64) -> f64 {
        let d = &self.data;
        if d.te > 0.0 {
            x[EFD]
        } else {
            (d.k * self.lead_lag(x, ec)).clamp(d.emin, d.emax)
        }
    }

    fn lead_lag(&self, x: &[f64], ec: f64) -> f64 {
        let u = self.vref - ec;
        x[XL] + self.data.ta_over_tb * (u - x[XL])
    }

    /// Derivatives.
    #[inline]
    pub fn derivatives(&self, x: &[f64], ec: f64, dx: &mut [f64]) {
        let d = &self.data;
        dx[XL] = (self.vref - ec - x[XL]) / d.tb;
        dx[EFD] = if d.te > 0.0 {
            let de = (d.k * self.lead_lag(x, ec) - x[EFD]) / d.te;
            super::non_windup(x[EFD], de, d.emin, d.emax)
        } else {
            0.0
        };
    }

    /// The limited state: its index, lower and upper limit (the field voltage).
    #[inline(always)]
    pub fn limit(&self) -> (usize, f64, f64) {
        (EFD, self.data.emin, self.data.emax)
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
    fn equilibrium_and_step_response() {
        let d = SexsData {
            ta_over_tb: 0.1,
            tb: 10.0,
            k: 100.0,
            te: 0.1,
            emin: 0.0,
            emax: 4.0,
        };
        let mut e = Sexs::new(&d).unwrap();
        let (x, issue) = e.initialize(1.0, 2.0, false);
        assert!(issue.is_none());
        let mut dx = [0.0; 2];
        e.derivatives(&x, 1.0, &mut dx);
        assert!(dx.iter().all(|v| v.abs() < 1e-12));
        // A 0.01 pu voltage dip: the lead-lag passes TA/TB = 0.1 at once, so Efd moves at
        // K * 0.1 * 0.01 / TE = 1 pu/s.
        e.derivatives(&x, 0.99, &mut dx);
        assert!((dx[1] - 1.0).abs() < 1e-9, "{dx:?}");
    }
}
