//! EXST1: IEEE type ST1 (static) excitation system, PSS/E's form.
//!
//! ```text
//! TR dVm/dt = Ec - Vm                                  (TR = 0: Vm = Ec)
//! Vi = clamp(Vref - Vm - VF, VIMIN, VIMAX)
//! TB dxl/dt = Vi - xl,  y = xl + (TC/TB)(Vi - xl)      (TB = 0: y = Vi)
//! TA dVR/dt = KA y - VR                                (TA = 0: VR = KA y)
//! Efd = clamp(VR, Ec VRMIN, Ec VRMAX - KC Ifd)         (non-windup on VR)
//! VF = KF/TF (Efd - xf),  TF dxf/dt = Efd - xf
//! ```

use super::InitIssue;
use crate::case::dyr::Exst1 as Exst1Data;

const VM: usize = 0;
const XL: usize = 1;
const VR: usize = 2;
const XF: usize = 3;
/// Number of states.
pub const N_STATES: usize = 4;

/// An EXST1 exciter.
#[derive(Debug, Clone)]
pub struct Exst1 {
    /// DYR parameters (limits possibly relaxed).
    pub data: Exst1Data,
    /// Voltage reference, set at initialization.
    pub vref: f64,
}

impl Exst1 {
    /// Validates the data.
    ///
    /// # Errors
    /// The offending parameter.
    pub fn new(data: &Exst1Data) -> Result<Exst1, String> {
        if data.tr < 0.0 || data.tb < 0.0 || data.ta < 0.0 || data.tc < 0.0 {
            return Err("time constants must not be negative".into());
        }
        if data.kf != 0.0 && !(data.tf > 0.0) {
            return Err(format!(
                "TF must be positive when KF is not zero, got {}",
                data.tf
            ));
        }
        if data.ka == 0.0 {
            return Err("KA must not be zero".into());
        }
        Ok(Exst1 {
            data: data.clone(),
            vref: 1.0,
        })
    }

    fn bounds(&self, ec: f64, ifd: f64) -> (f64, f64) {
        let d = &self.data;
        super::static_field_bounds(ec, ifd, d.vrmin, d.vrmax, d.kc)
    }

    /// Initializes for terminal voltage `ec`, field voltage `efd` and field current `ifd`.
    pub fn initialize(
        &mut self,
        ec: f64,
        efd: f64,
        ifd: f64,
        relax: bool,
    ) -> ([f64; N_STATES], Option<InitIssue>) {
        let d = &mut self.data;
        let mut issue = super::check_static_field_limit(
            "EXST1",
            (efd, ec, ifd, d.kc),
            &mut d.vrmin,
            &mut d.vrmax,
            relax,
        );
        let y = efd / self.data.ka;
        self.vref = ec + y;
        if y > self.data.vimax || y < self.data.vimin {
            let d = &mut self.data;
            let found = super::check_initial_limit(
                "EXST1",
                "error signal",
                y,
                ("VIMIN", &mut d.vimin),
                ("VIMAX", &mut d.vimax),
                relax,
            );
            issue = issue.or(found);
        }
        ([ec, y, efd, efd], issue)
    }

    /// Field voltage.
    #[inline]
    pub fn efd(&self, x: &[f64], ec: f64, ifd: f64) -> f64 {
        let (lo, hi) = self.bounds(ec, ifd);
        x[VR].clamp(lo, hi.max(lo))
    }

    /// Derivatives.
    #[inline]
    pub fn derivatives(&self, x: &[f64], ec: f64, ifd: f64, dx: &mut [f64]) {
        let d = &self.data;
        let vm = if d.tr > 0.0 {
            dx[VM] = (ec - x[VM]) / d.tr;
            x[VM]
        } else {
            dx[VM] = 0.0;
            ec
        };
        let efd = self.efd(x, ec, ifd);
        let vf = if d.kf != 0.0 {
            d.kf / d.tf * (efd - x[XF])
        } else {
            0.0
        };
        dx[XF] = if d.kf != 0.0 {
            (efd - x[XF]) / d.tf
        } else {
            0.0
        };
        let vi = (self.vref - vm - vf).clamp(d.vimin, d.vimax);
        let (y, dxl) = super::lead_lag(vi, x[XL], d.tc, d.tb);
        dx[XL] = dxl;
        let (lo, hi) = self.bounds(ec, ifd);
        let dvr = if d.ta > 0.0 {
            (d.ka * y - x[VR]) / d.ta
        } else {
            0.0
        };
        dx[VR] = super::non_windup(x[VR], dvr, lo, hi);
    }

    /// Keeps `VR` within its (voltage-dependent) limits; with `TA = 0` sets it algebraically.
    #[inline]
    pub fn enforce_limits(&self, x: &mut [f64], ec: f64, ifd: f64) {
        let (lo, hi) = self.bounds(ec, ifd);
        x[VR] = x[VR].clamp(lo, hi.max(lo));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn equilibrium_and_gain() {
        let d = Exst1Data {
            tr: 0.02,
            vimax: 0.2,
            vimin: -0.2,
            tc: 1.0,
            tb: 10.0,
            ka: 200.0,
            ta: 0.02,
            vrmax: 6.0,
            vrmin: -5.0,
            kc: 0.05,
            kf: 0.0,
            tf: 1.0,
        };
        let mut e = Exst1::new(&d).unwrap();
        let (x, issue) = e.initialize(1.02, 2.0, 1.8, false);
        assert!(issue.is_none());
        // Vref = Ec + Efd / KA = 1.02 + 0.01.
        assert!((e.vref - 1.03).abs() < 1e-12);
        let mut dx = [0.0; N_STATES];
        e.derivatives(&x, 1.02, 1.8, &mut dx);
        assert!(dx.iter().all(|v| v.abs() < 1e-12), "{dx:?}");
        // Upper limit: Ec VRMAX - KC Ifd = 6.12 - 0.09.
        assert!((e.efd(&[1.0, 0.0, 99.0, 0.0], 1.02, 1.8) - 6.03).abs() < 1e-12);
    }
}
