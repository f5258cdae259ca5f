//! IEEET1: the IEEE type 1 excitation system, PSS/E's form.
//!
//! ```text
//! TR dVm/dt  = Ec - Vm                       (TR = 0: Vm = Ec)
//! TA dVR/dt  = KA (Vref - Vm - VF) - VR      VRMIN <= VR <= VRMAX, non-windup
//! TE dEfd/dt = VR - (KE + SE(Efd)) Efd       SE(Efd) Efd = B (Efd - A)^2 through (E1, SE1), (E2, SE2)
//! VF = KF/TF (Efd - xf),  TF dxf/dt = Efd - xf     (rate feedback KF s / (1 + TF s))
//! ```
//! Initialization holds `Efd` at the generator's need: `VR0 = (KE + SE(Efd0)) Efd0`,
//! `Vref = Ec0 + VR0/KA`. A `VR0` outside `[VRMIN, VRMAX]` is reported, and either kept (the
//! data as given: `VR` clamps and `Efd` drifts, as in the reference simulator) or resolved by
//! moving the violated limit to `VR0`.

use super::saturation::QuadraticSaturation;
use super::InitIssue;
use crate::case::dyr::Ieeet1 as Ieeet1Data;

/// Measured voltage.
pub const VM: usize = 0;
/// Regulator output.
pub const VR: usize = 1;
/// Field voltage.
pub const EFD: usize = 2;
/// Rate-feedback state.
pub const XF: usize = 3;
/// Number of states.
pub const N_STATES: usize = 4;

/// An IEEET1 exciter.
#[derive(Debug, Clone)]
pub struct Ieeet1 {
    /// DYR parameters (limits possibly relaxed at initialization).
    pub data: Ieeet1Data,
    sat: QuadraticSaturation,
    /// Voltage reference, set at initialization.
    pub vref: f64,
    /// `1/TR` (0 without a transducer), `1/TA`, `1/TE`, `1/TF` and `KF/TF` (0 without rate
    /// feedback): multiplications in the derivatives, which run twice per step.
    inv_tr: f64,
    inv_ta: f64,
    inv_te: f64,
    inv_tf: f64,
    kf_over_tf: f64,
}

impl Ieeet1 {
    /// Validates the data.
    ///
    /// # Errors
    /// The offending parameter.
    pub fn new(data: &Ieeet1Data) -> Result<Ieeet1, String> {
        if !(data.ta > 0.0) {
            return Err(format!("TA must be positive, got {}", data.ta));
        }
        if !(data.te > 0.0) {
            return Err(format!("TE must be positive, got {}", data.te));
        }
        // The initialization divides the regulator output by KA for the reference.
        if data.ka == 0.0 || !data.ka.is_finite() {
            return Err(format!("KA must be finite and not zero, got {}", data.ka));
        }
        if data.kf != 0.0 && !(data.tf > 0.0) {
            return Err(format!(
                "TF must be positive when KF is not zero, got {}",
                data.tf
            ));
        }
        if data.tr < 0.0 || data.vrmax < data.vrmin {
            return Err(format!(
                "need TR >= 0 and VRMAX >= VRMIN, got TR {} VRMAX {} VRMIN {}",
                data.tr, data.vrmax, data.vrmin
            ));
        }
        let sat = if data.e1 > 0.0 && data.e2 > data.e1 {
            QuadraticSaturation::through(data.e1, data.se1, data.e2, data.se2)?
        } else if data.se1 == 0.0 && data.se2 == 0.0 {
            QuadraticSaturation::NONE
        } else {
            return Err(format!(
                "saturation points need 0 < E1 < E2, got E1 {} E2 {}",
                data.e1, data.e2
            ));
        };
        let rate_feedback = data.kf != 0.0;
        Ok(Ieeet1 {
            data: data.clone(),
            sat,
            vref: 1.0,
            inv_tr: if data.tr > 0.0 { 1.0 / data.tr } else { 0.0 },
            inv_ta: 1.0 / data.ta,
            inv_te: 1.0 / data.te,
            inv_tf: if rate_feedback { 1.0 / data.tf } else { 0.0 },
            kf_over_tf: if rate_feedback {
                data.kf / data.tf
            } else {
                0.0
            },
        })
    }

    /// Initializes for terminal voltage `ec` and field voltage `efd`. With `relax_limits`, a
    /// violated VR limit moves to the initial value. Returns the states and any limit issue.
    pub fn initialize(
        &mut self,
        ec: f64,
        efd: f64,
        relax_limits: bool,
    ) -> ([f64; N_STATES], Option<InitIssue>) {
        let d = &mut self.data;
        let vr = (d.ke + self.sat.factor(efd)) * efd;
        self.vref = ec + vr / d.ka;
        let issue = super::check_initial_limit(
            "IEEET1",
            "VR",
            vr,
            ("VRMIN", &mut d.vrmin),
            ("VRMAX", &mut d.vrmax),
            relax_limits,
        );
        ([ec, vr.clamp(d.vrmin, d.vrmax), efd, efd], issue)
    }

    /// Field voltage output.
    #[inline(always)]
    pub fn efd(&self, x: &[f64]) -> f64 {
        x[EFD]
    }

    /// Derivatives for terminal voltage magnitude `ec`.
    #[inline(always)]
    pub fn derivatives(&self, x: &[f64], ec: f64, dx: &mut [f64]) {
        let d = &self.data;
        let vm = if d.tr > 0.0 {
            dx[VM] = (ec - x[VM]) * self.inv_tr;
            x[VM]
        } else {
            dx[VM] = 0.0;
            ec
        };
        // Without rate feedback both factors are zero.
        let vf = self.kf_over_tf * (x[EFD] - x[XF]);
        dx[XF] = (x[EFD] - x[XF]) * self.inv_tf;
        let dvr = (d.ka * (self.vref - vm - vf) - x[VR]) * self.inv_ta;
        // Non-windup limit: at a limit, VR only moves back inside.
        dx[VR] = super::non_windup(x[VR], dvr, d.vrmin, d.vrmax);
        dx[EFD] = (x[VR] - d.ke * x[EFD] - self.sat.excess(x[EFD])) * self.inv_te;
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

    fn data() -> Ieeet1Data {
        // 300-bus: TR 0, KA .05, TA 20, VRMAX 6.812, VRMIN 1.395, KE 1, TE .7, KF 0, TF .04, SW 0,
        // E1 2.675, SE1 .4135, E2 3.567, SE2 .907.
        Ieeet1Data {
            tr: 0.0,
            ka: 0.05,
            ta: 20.0,
            vrmax: 6.812,
            vrmin: 1.395,
            ke: 1.0,
            te: 0.7,
            kf: 0.0,
            tf: 0.04,
            switch: 0.0,
            e1: 2.675,
            se1: 0.4135,
            e2: 3.567,
            se2: 0.907,
        }
    }

    /// KA = 0 would make the reference infinite (the initialization divides by it): an input
    /// error naming KA, not a simulation that diverges at its first step.
    #[test]
    fn a_zero_gain_is_refused() {
        for ka in [0.0, f64::NAN] {
            let err = Ieeet1::new(&Ieeet1Data { ka, ..data() }).err().unwrap();
            assert!(err.starts_with("KA must be finite and not zero"), "{err}");
        }
    }

    #[test]
    fn equilibrium_and_reference() {
        let mut e = Ieeet1::new(&data()).unwrap();
        let (x, issue) = e.initialize(1.01, 2.675, false);
        assert!(issue.is_none());
        // VR0 = (KE + SE(E1)) E1 = 1.4135 * 2.675 = 3.7811; Vref = 1.01 + 3.7811 / 0.05.
        assert!((x[VR] - 1.4135 * 2.675).abs() < 1e-12);
        assert!((e.vref - (1.01 + 1.4135 * 2.675 / 0.05)).abs() < 1e-9);
        let mut dx = [0.0; N_STATES];
        e.derivatives(&x, 1.01, &mut dx);
        assert!(dx.iter().all(|d| d.abs() < 1e-12), "{dx:?}");
        // A voltage dip raises VR.
        e.derivatives(&x, 0.9, &mut dx);
        assert!((dx[VR] - 0.05 * 0.11 / 20.0).abs() < 1e-12);
    }

    #[test]
    fn limit_violation_is_reported_and_optionally_relaxed() {
        // The seven small units of the 300-bus case: VR0 = 1.3924 < VRMIN = 1.395 (reference
        // README, section 6). Efd0 with VR0 = 1.3924: (1 + SE(Efd)) Efd = 1.3924, SE = 0 below A.
        let mut e = Ieeet1::new(&data()).unwrap();
        let (x, issue) = e.initialize(0.99, 1.3924, false);
        let issue = issue.expect("violation reported");
        assert_eq!((issue.model, issue.parameter), ("IEEET1", "VRMIN"));
        assert!(issue.message.contains("kept as given"));
        assert_eq!(x[VR], 1.395, "VR starts clamped");
        let mut r = Ieeet1::new(&data()).unwrap();
        let (x, issue) = r.initialize(0.99, 1.3924, true);
        assert!(issue.unwrap().message.contains("relaxed"));
        assert!((r.data.vrmin - 1.3924).abs() < 1e-12 && (x[VR] - 1.3924).abs() < 1e-12);
    }
}
