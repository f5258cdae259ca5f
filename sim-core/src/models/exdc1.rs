//! EXDC1: IEEE type DC1 excitation system, PSS/E's form.
//!
//! ```text
//! TR dVm/dt = Ec - Vm
//! y = lead-lag (1 + s TC)/(1 + s TB) of (Vref - Vm - VF)
//! TA dVR/dt = KA y - VR,   VRMIN <= VR <= VRMAX (non-windup)
//! TE dEfd/dt = VR - (KE + SE(Efd)) Efd,  SE(Efd) Efd = B (Efd - A)^2 through (E1, SE1), (E2, SE2)
//! VF = KF/TF1 (Efd - xf),   TF1 dxf/dt = Efd - xf
//! ```

use super::saturation::QuadraticSaturation;
use super::InitIssue;
use crate::case::dyr::Exdc1 as Exdc1Data;

const VM: usize = 0;
const XL: usize = 1;
const VR: usize = 2;
const EFD: usize = 3;
const XF: usize = 4;
/// Number of states.
pub const N_STATES: usize = 5;

/// An EXDC1 exciter.
#[derive(Debug, Clone)]
pub struct Exdc1 {
    /// DYR parameters.
    pub data: Exdc1Data,
    sat: QuadraticSaturation,
    /// Voltage reference.
    pub vref: f64,
}

impl Exdc1 {
    /// Validates the data.
    ///
    /// # Errors
    /// The offending parameter.
    pub fn new(data: &Exdc1Data) -> Result<Exdc1, String> {
        if !(data.ta > 0.0 && data.te > 0.0) || data.ka == 0.0 {
            return Err(format!(
                "need TA > 0, TE > 0, KA != 0 (TA {}, TE {}, KA {})",
                data.ta, data.te, data.ka
            ));
        }
        if data.kf != 0.0 && !(data.tf1 > 0.0) {
            return Err(format!(
                "TF1 must be positive when KF is not zero, got {}",
                data.tf1
            ));
        }
        let sat = if data.se1 == 0.0 && data.se2 == 0.0 {
            QuadraticSaturation::NONE
        } else {
            QuadraticSaturation::through(data.e1, data.se1, data.e2, data.se2)?
        };
        Ok(Exdc1 {
            data: data.clone(),
            sat,
            vref: 1.0,
        })
    }

    /// Initializes for terminal voltage and field voltage.
    pub fn initialize(
        &mut self,
        ec: f64,
        efd: f64,
        relax: bool,
    ) -> ([f64; N_STATES], Option<InitIssue>) {
        let d = &mut self.data;
        let vr = (d.ke + self.sat.factor(efd)) * efd;
        let issue = super::check_initial_limit(
            "EXDC1",
            "VR",
            vr,
            ("VRMIN", &mut d.vrmin),
            ("VRMAX", &mut d.vrmax),
            relax,
        );
        let y = vr / d.ka;
        self.vref = ec + y;
        ([ec, y, vr.clamp(d.vrmin, d.vrmax), efd, efd], issue)
    }

    /// Field voltage.
    #[inline]
    pub fn efd(&self, x: &[f64]) -> f64 {
        x[EFD]
    }

    /// Derivatives.
    #[inline]
    pub fn derivatives(&self, x: &[f64], ec: f64, dx: &mut [f64]) {
        let d = &self.data;
        let vm = if d.tr > 0.0 {
            dx[VM] = (ec - x[VM]) / d.tr;
            x[VM]
        } else {
            dx[VM] = 0.0;
            ec
        };
        let vf = if d.kf != 0.0 {
            d.kf / d.tf1 * (x[EFD] - x[XF])
        } else {
            0.0
        };
        dx[XF] = if d.kf != 0.0 {
            (x[EFD] - x[XF]) / d.tf1
        } else {
            0.0
        };
        let u = self.vref - vm - vf;
        let (y, dxl) = super::lead_lag(u, x[XL], d.tc, d.tb);
        dx[XL] = dxl;
        let dvr = (d.ka * y - x[VR]) / d.ta;
        dx[VR] = super::non_windup(x[VR], dvr, d.vrmin, d.vrmax);
        dx[EFD] = (x[VR] - (d.ke + self.sat.factor(x[EFD])) * x[EFD]) / d.te;
    }

    /// The limited state: its index, lower and upper limit (the regulator output).
    #[inline(always)]
    pub fn limit(&self) -> (usize, f64, f64) {
        (VR, self.data.vrmin, self.data.vrmax)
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
    fn equilibrium_with_saturation() {
        // GridPACK 39-bus record: TR 0, KA 40, TA .1, TB 0, TC 0, VRMAX 1, VRMIN -1, KE .1,
        // TE .5, KF .05, TF1 .7, SW 0, E1 2.8, SE1 .08, E2 3.7, SE2 .33.
        let d = Exdc1Data {
            tr: 0.0,
            ka: 40.0,
            ta: 0.1,
            tb: 0.0,
            tc: 0.0,
            vrmax: 1.0,
            vrmin: -1.0,
            ke: 0.1,
            te: 0.5,
            kf: 0.05,
            tf1: 0.7,
            switch: 0.0,
            e1: 2.8,
            se1: 0.08,
            e2: 3.7,
            se2: 0.33,
        };
        let mut e = Exdc1::new(&d).unwrap();
        let (x, issue) = e.initialize(1.0, 2.0, false);
        // VR0 = (KE + SE(2.0)) 2.0: SE(2.0) = 0 below the curve's start A = 2.63.
        assert!(issue.is_none());
        assert!((x[VR] - 0.2).abs() < 1e-12);
        let mut dx = [0.0; N_STATES];
        e.derivatives(&x, 1.0, &mut dx);
        assert!(dx.iter().all(|v| v.abs() < 1e-12), "{dx:?}");
        // A high Efd needs more than VRMAX = 1: reported.
        let (_, issue) = Exdc1::new(&d).unwrap().initialize(1.0, 3.7, false);
        assert_eq!(issue.unwrap().parameter, "VRMAX");
    }
}
