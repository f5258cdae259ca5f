//! GENSAL: the salient-pole generator with sub-transient dynamics, PSS/E's form.
//!
//! States (machine base): `E'q`, `psi_kd`, `psi''q`, speed deviation, rotor angle. The d axis is
//! GENROU's; the q axis has only the sub-transient circuit, and saturation is on the d axis as a
//! function of `E'q`:
//!
//! ```text
//! psi''d = g_d1 E'q + (1 - g_d1) psi_kd
//! T'do  dE'q/dt   = Efd - XadIfd
//! XadIfd          = E'q (1 + S(E'q)) + (Xd - X'd)(Id - g_d2 (psi_kd + (X'd - Xl) Id - E'q))
//! T''do dpsikd/dt = E'q - psi_kd - (X'd - Xl) Id
//! T''qo dpsi''q/dt = -psi''q - (Xq - X''q) Iq
//! ```
//! with the stator, swing equation and conventions of [`super::genrou`].

use num_complex::Complex64 as C64;

use super::genrou::{Electrical, GenrouForm};
use super::saturation::QuadraticSaturation;
use super::to_dq;
use crate::case::dyr::Gensal as GensalData;

/// `E'q`.
pub const EQP: usize = 0;
/// `psi_kd`.
pub const PSIKD: usize = 1;
/// `psi''q`.
pub const PSIQPP: usize = 2;
/// Speed deviation.
pub const DW: usize = 3;
/// Rotor angle.
pub const DELTA: usize = 4;
/// Number of states.
pub const N_STATES: usize = 5;

/// A GENSAL unit.
#[derive(Debug, Clone)]
pub struct Gensal {
    /// DYR parameters.
    pub data: GensalData,
    /// Stator resistance, pu on MBASE.
    pub ra: f64,
    /// `R_a + j X''d`, pu on MBASE.
    pub z_pp: C64,
    sat: QuadraticSaturation,
    gd1: f64,
    gd2: f64,
    omega_s: f64,
    form: GenrouForm,
}

impl Gensal {
    /// Validates the data.
    ///
    /// # Errors
    /// The offending parameter.
    pub fn new(
        data: &GensalData,
        ra: f64,
        base_frequency_hz: f64,
        form: GenrouForm,
    ) -> Result<Gensal, String> {
        let p = data;
        for (name, v) in [
            ("T'do", p.tdo_p),
            ("T''do", p.tdo_pp),
            ("T''qo", p.tqo_pp),
            ("H", p.h),
        ] {
            if !(v > 0.0) {
                return Err(format!("{name} must be positive, got {v}"));
            }
        }
        if !(p.xd_p > p.xl && p.xd_pp >= p.xl && p.xd_pp <= p.xd_p && p.xq >= p.xd_pp) {
            return Err(format!(
                "reactances must satisfy Xl <= X''d <= X'd, X''d <= Xq (Xl {}, X''d {}, X'd {}, Xq {})",
                p.xl, p.xd_pp, p.xd_p, p.xq
            ));
        }
        Ok(Gensal {
            data: p.clone(),
            ra,
            z_pp: C64::new(ra, p.xd_pp),
            sat: QuadraticSaturation::through(1.0, p.s10, 1.2, p.s12)?,
            gd1: (p.xd_pp - p.xl) / (p.xd_p - p.xl),
            gd2: (p.xd_p - p.xd_pp) / ((p.xd_p - p.xl) * (p.xd_p - p.xl)),
            omega_s: 2.0 * std::f64::consts::PI * base_frequency_hz,
            form,
        })
    }

    /// Internal voltage `E''` as a network phasor.
    #[inline]
    pub fn e_pp(&self, x: &[f64]) -> C64 {
        self.source_and_rotation(x).0
    }

    /// `E''` and the rotation `j e^{-j delta}` (network to dq), computed together so a step
    /// needs one `sin_cos` per machine and stage.
    #[inline]
    pub fn source_and_rotation(&self, x: &[f64]) -> (C64, C64) {
        let rot = super::rotation(x[DELTA]);
        (self.source_with_rotation(x, rot), rot)
    }

    /// `E''` for the rotation `rot` of the states' rotor angle.
    #[inline]
    pub fn source_with_rotation(&self, x: &[f64], rot: C64) -> C64 {
        let psi_d = self.gd1 * x[EQP] + (1.0 - self.gd1) * x[PSIKD];
        let speed = if self.form.speed_voltage {
            1.0 + x[DW]
        } else {
            1.0
        };
        C64::new(-x[PSIQPP], psi_d) * speed * rot.conj()
    }

    /// Initializes from terminal voltage and machine-base current; returns states, `Efd`, `Pm`.
    pub fn initialize(&self, v: C64, i: C64) -> ([f64; N_STATES], f64, f64) {
        let p = &self.data;
        let e_pp = v + self.z_pp * i;
        let delta = (e_pp + C64::new(0.0, p.xq - p.xd_pp) * i).arg();
        let i_dq = to_dq(i, delta);
        let e_dq = to_dq(e_pp, delta);
        let (id, iq) = (i_dq.re, i_dq.im);
        let (psi_d, psi_q) = (e_dq.im, -e_dq.re);
        let eqp = psi_d + (p.xd_p - p.xd_pp) * id;
        let psikd = eqp - (p.xd_p - p.xl) * id;
        let efd = eqp * (1.0 + self.sat.factor(eqp)) + (p.xd - p.xd_p) * id;
        let pm = psi_d * iq - psi_q * id;
        ([eqp, psikd, psi_q, 0.0, delta], efd, pm)
    }

    /// Electrical quantities for terminal voltage `v`.
    #[inline]
    pub fn electrical(&self, x: &[f64], v: C64) -> Electrical {
        let (e, rot) = self.source_and_rotation(x);
        self.electrical_with(x, v, e, rot, self.saturation(x))
    }

    /// The saturation factor `S(E'q)` for the states.
    #[inline]
    pub fn saturation(&self, x: &[f64]) -> f64 {
        self.sat.factor(x[EQP])
    }

    /// [`Gensal::electrical`] with `E''`, the rotation and the saturation already known.
    #[inline]
    pub fn electrical_with(&self, x: &[f64], v: C64, e_pp: C64, rot: C64, sat: f64) -> Electrical {
        let p = &self.data;
        let i_dq = (e_pp - v) / self.z_pp * rot;
        let (id, iq) = (i_dq.re, i_dq.im);
        let psi_d = self.gd1 * x[EQP] + (1.0 - self.gd1) * x[PSIKD];
        let psi_q = x[PSIQPP];
        let xadifd = x[EQP] * (1.0 + sat)
            + (p.xd - p.xd_p) * (id - self.gd2 * (x[PSIKD] + (p.xd_p - p.xl) * id - x[EQP]));
        Electrical {
            id,
            iq,
            psi_d,
            psi_q,
            sat,
            xadifd,
            te: psi_d * iq - psi_q * id,
        }
    }

    /// Derivatives (see the module documentation).
    #[inline]
    pub fn derivatives(&self, x: &[f64], el: &Electrical, efd: f64, pm: f64, dx: &mut [f64]) {
        let p = &self.data;
        dx[EQP] = (efd - el.xadifd) / p.tdo_p;
        dx[PSIKD] = (x[EQP] - x[PSIKD] - (p.xd_p - p.xl) * el.id) / p.tdo_pp;
        dx[PSIQPP] = (-x[PSIQPP] - (p.xq - p.xd_pp) * el.iq) / p.tqo_pp;
        let dw = x[DW];
        dx[DW] = (self.form.mechanical_torque(pm, p.d, dw) - el.te) / (2.0 * p.h);
        dx[DELTA] = self.omega_s * dw;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data() -> GensalData {
        // The GridPACK 39-bus GENSAL record: T'do 7, T''do .03, T''qo .035, H 3, D 1, Xd 1.2,
        // Xq .8, X'd .22, X''d .2, Xl .16, S(1.0) .05, S(1.2) .3.
        GensalData {
            tdo_p: 7.0,
            tdo_pp: 0.03,
            tqo_pp: 0.035,
            h: 3.0,
            d: 1.0,
            xd: 1.2,
            xq: 0.8,
            xd_p: 0.22,
            xd_pp: 0.2,
            xl: 0.16,
            s10: 0.05,
            s12: 0.3,
        }
    }

    #[test]
    fn initialization_is_an_equilibrium() {
        let g = Gensal::new(&data(), 0.002, 60.0, GenrouForm::PSSE).unwrap();
        let v = C64::from_polar(1.03, -0.2);
        let i = (C64::new(0.9, 0.25) / v).conj();
        let (x, efd, pm) = g.initialize(v, i);
        let el = g.electrical(&x, v);
        let mut dx = [0.0; N_STATES];
        g.derivatives(&x, &el, efd, pm, &mut dx);
        assert!(dx.iter().all(|d| d.abs() < 1e-12), "{dx:?}");
        assert!((pm - (0.9 + 0.002 * i.norm_sqr())).abs() < 1e-12);
    }

    #[test]
    fn unsaturated_salient_pole_by_hand() {
        // V = 1, I = 1 in phase, Ra = 0, Xq = 0.8: q axis along 1 + j0.8 (38.66 deg),
        // Id = sin(38.66 deg) = 0.6247, Vq = cos = 0.7809, Efd = Vq + Xd Id = 0.7809 + 1.2 * 0.6247.
        let mut d = data();
        d.s10 = 0.0;
        d.s12 = 0.0;
        let g = Gensal::new(&d, 0.0, 60.0, GenrouForm::PSSE).unwrap();
        let (x, efd, _) = g.initialize(C64::new(1.0, 0.0), C64::new(1.0, 0.0));
        assert!((x[DELTA].to_degrees() - 38.659_81).abs() < 1e-4);
        assert!((efd - (0.780_869 + 1.2 * 0.624_695)).abs() < 1e-5, "{efd}");
    }
}
