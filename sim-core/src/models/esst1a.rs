//! ESST1A: IEEE type ST1A excitation system, PSS/E's form without stabilizer or
//! under-excitation limiter inputs (VS = VUEL = VOEL = 0; the UEL and VOS codes are kept).
//!
//! ```text
//! TR dVm/dt = Ec - Vm
//! Vi  = clamp(Vref - Vm - VF, VIMIN, VIMAX)
//! y1  = lead-lag (1 + s TC)/(1 + s TB) of Vi,   y2 = lead-lag (1 + s TC1)/(1 + s TB1) of y1
//! TA dVA/dt = KA y2 - VA,   VAMIN <= VA <= VAMAX (non-windup; TA = 0: VA = KA y2)
//! Efd = clamp(VA - KLR max(0, Ifd - ILR), Ec VRMIN, Ec VRMAX - KC Ifd)
//! VF  = KF/TF (Efd - xf),   TF dxf/dt = Efd - xf
//! ```

use super::InitIssue;
use crate::case::dyr::Esst1a as Esst1aData;

const VM: usize = 0;
const X1: usize = 1;
const X2: usize = 2;
const VA: usize = 3;
const XF: usize = 4;
/// Number of states.
pub const N_STATES: usize = 5;

/// An ESST1A exciter.
#[derive(Debug, Clone)]
pub struct Esst1a {
    /// DYR parameters.
    pub data: Esst1aData,
    /// Voltage reference.
    pub vref: f64,
}

impl Esst1a {
    /// Validates the data.
    ///
    /// # Errors
    /// The offending parameter.
    pub fn new(data: &Esst1aData) -> Result<Esst1a, String> {
        if data.ka == 0.0 {
            return Err("KA must not be zero".into());
        }
        if data.kf != 0.0 && !(data.tf > 0.0) {
            return Err(format!(
                "TF must be positive when KF is not zero, got {}",
                data.tf
            ));
        }
        if data.tr < 0.0 || data.ta < 0.0 || data.tb < 0.0 || data.tb1 < 0.0 {
            return Err("time constants must not be negative".into());
        }
        Ok(Esst1a {
            data: data.clone(),
            vref: 1.0,
        })
    }

    fn current_limit(&self, ifd: f64) -> f64 {
        self.data.klr * (ifd - self.data.ilr).max(0.0)
    }

    fn bounds(&self, ec: f64, ifd: f64) -> (f64, f64) {
        let d = &self.data;
        super::static_field_bounds(ec, ifd, d.vrmin, d.vrmax, d.kc)
    }

    /// Initializes for terminal voltage, field voltage and field current.
    pub fn initialize(
        &mut self,
        ec: f64,
        efd: f64,
        ifd: f64,
        relax: bool,
    ) -> ([f64; N_STATES], Option<InitIssue>) {
        let d = &mut self.data;
        let mut issue = super::check_static_field_limit(
            "ESST1A",
            (efd, ec, ifd, d.kc),
            &mut d.vrmin,
            &mut d.vrmax,
            relax,
        );
        let va = efd + self.current_limit(ifd);
        if va > self.data.vamax || va < self.data.vamin {
            let name = if va > self.data.vamax {
                "VAMAX"
            } else {
                "VAMIN"
            };
            issue.get_or_insert(InitIssue {
                model: "ESST1A",
                parameter: name,
                message: format!("initial VA = {va:.4} violates {name}"),
                initial: va,
                given: if va > self.data.vamax {
                    self.data.vamax
                } else {
                    self.data.vamin
                },
                relaxed: relax,
            });
            if relax {
                if va > self.data.vamax {
                    self.data.vamax = va;
                } else {
                    self.data.vamin = va;
                }
            }
        }
        let y = va / self.data.ka;
        self.vref = ec + y;
        ([ec, y, y, va, efd], issue)
    }

    fn va(&self, x: &[f64], y2: f64) -> f64 {
        let d = &self.data;
        if d.ta > 0.0 {
            x[VA]
        } else {
            (d.ka * y2).clamp(d.vamin, d.vamax)
        }
    }

    fn chain(&self, x: &[f64], ec: f64, efd: f64) -> (f64, [f64; 3]) {
        let d = &self.data;
        let vm = if d.tr > 0.0 { x[VM] } else { ec };
        let vf = if d.kf != 0.0 {
            d.kf / d.tf * (efd - x[XF])
        } else {
            0.0
        };
        let vi = (self.vref - vm - vf).clamp(d.vimin, d.vimax);
        let (y1, dx1) = super::lead_lag(vi, x[X1], d.tc, d.tb);
        let (y2, dx2) = super::lead_lag(y1, x[X2], d.tc1, d.tb1);
        (
            y2,
            [if d.tr > 0.0 { (ec - x[VM]) / d.tr } else { 0.0 }, dx1, dx2],
        )
    }

    /// Field voltage. With `TA = 0` the regulator is algebraic; `Efd` then uses the rate
    /// feedback of the previous state (the loop has no algebraic solution otherwise).
    #[inline]
    pub fn efd(&self, x: &[f64], ec: f64, ifd: f64) -> f64 {
        let efd_prev = x[XF];
        let (y2, _) = self.chain(x, ec, efd_prev);
        let (lo, hi) = self.bounds(ec, ifd);
        (self.va(x, y2) - self.current_limit(ifd)).clamp(lo, hi.max(lo))
    }

    /// Derivatives.
    #[inline]
    pub fn derivatives(&self, x: &[f64], ec: f64, ifd: f64, dx: &mut [f64]) {
        let d = &self.data;
        let efd = self.efd(x, ec, ifd);
        let (y2, [dvm, dx1, dx2]) = self.chain(x, ec, efd);
        dx[VM] = dvm;
        dx[X1] = dx1;
        dx[X2] = dx2;
        dx[VA] = if d.ta > 0.0 {
            let dva = (d.ka * y2 - x[VA]) / d.ta;
            super::non_windup(x[VA], dva, d.vamin, d.vamax)
        } else {
            0.0
        };
        dx[XF] = if d.kf != 0.0 {
            (efd - x[XF]) / d.tf
        } else {
            0.0
        };
    }

    /// The limited state: its index, lower and upper limit (the amplifier output).
    #[inline(always)]
    pub fn limit(&self) -> (usize, f64, f64) {
        (VA, self.data.vamin, self.data.vamax)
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

    fn data() -> Esst1aData {
        // GridPACK 39-bus record: TR 0, VIMAX 999, VIMIN -999, TC 1, TB 10, TC1 0, TB1 0, KA 178.9,
        // TA .02, VAMAX 999, VAMIN -999, VRMAX 10, VRMIN -10, KC .05, KF 0, TF 1, KLR 0, ILR 0.
        Esst1aData {
            tr: 0.0,
            vimax: 999.0,
            vimin: -999.0,
            tc: 1.0,
            tb: 10.0,
            tc1: 0.0,
            tb1: 0.0,
            ka: 178.9,
            ta: 0.02,
            vamax: 999.0,
            vamin: -999.0,
            vrmax: 10.0,
            vrmin: -10.0,
            kc: 0.05,
            kf: 0.0,
            tf: 1.0,
            klr: 0.0,
            ilr: 0.0,
        }
    }

    #[test]
    fn equilibrium_and_transient_gain() {
        let mut e = Esst1a::new(&data()).unwrap();
        let (x, issue) = e.initialize(1.0, 2.2, 2.0, false);
        assert!(issue.is_none());
        let mut dx = [0.0; N_STATES];
        e.derivatives(&x, 1.0, 2.0, &mut dx);
        assert!(dx.iter().all(|v| v.abs() < 1e-12), "{dx:?}");
        // A 0.01 pu dip passes TC/TB = 0.1 at once: dVA/dt = KA * 0.001 / TA.
        e.derivatives(&x, 0.99, 2.0, &mut dx);
        assert!((dx[VA] - 178.9 * 0.001 / 0.02).abs() < 1e-9, "{dx:?}");
    }
}
