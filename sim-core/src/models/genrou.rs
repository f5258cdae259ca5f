//! GENROU: the round-rotor generator with sub-transient dynamics, as PSS/E defines it.
//!
//! States (machine base): `E'q`, `psi_kd`, `E'd`, `psi_kq`, speed deviation `dw` (pu), rotor angle
//! `delta` (rad). With `X''q = X''d` (GENROU's assumption) the stator is a voltage
//! `E'' = -psi''q + j psi''d` behind `R_a + j X''d` (PSS/E neglects speed in the stator; the
//! option [`GenrouForm::speed_voltage`] multiplies `E''` by `1 + dw`), so its Norton admittance
//! is constant and the network stays linear in the states.
//!
//! Equations (Sauer and Pai's two-axis model with damper windings and leakage, PSS/E's
//! quadratic saturation on `|psi''|`, q-axis saturation scaled by `(Xq - Xl)/(Xd - Xl)`):
//!
//! ```text
//! psi''d = g_d1 E'q + (1 - g_d1) psi_kd           g_d1 = (X''d - Xl)/(X'd - Xl)
//! psi''q = -g_q1 E'd + (1 - g_q1) psi_kq          g_q1 = (X''q - Xl)/(X'q - Xl)
//! T'do  dE'q/dt  = Efd - E'q - (Xd - X'd)(Id - g_d2 (psi_kd + (X'd - Xl) Id - E'q)) - S psi''d
//! T''do dpsikd/dt = E'q - psi_kd - (X'd - Xl) Id
//! T'qo  dE'd/dt  = -E'd + (Xq - X'q)(Iq - g_q2 (psi_kq + (X'q - Xl) Iq + E'd)) + S k psi''q
//! T''qo dpsikq/dt = -E'd - psi_kq - (X'q - Xl) Iq
//! 2H ddw/dt = (Pm - D dw)/(1 + dw) - Te,   Te = psi''d Iq - psi''q Id,   ddelta/dt = w_s dw
//! ```
//! with `g_d2 = (X'd - X''d)/(X'd - Xl)^2`, `g_q2 = (X'q - X''q)/(X'q - Xl)^2`,
//! `S = S(|psi''|)` and `k = (Xq - Xl)/(Xd - Xl)`. `Pm` is mechanical power; PSS/E divides it
//! by speed to get torque.

use num_complex::Complex64 as C64;

use super::saturation::QuadraticSaturation;
use super::to_dq;
use crate::case::dyr::Genrou as GenrouData;

/// State indices.
pub const EQP: usize = 0;
/// `psi_kd`.
pub const PSIKD: usize = 1;
/// `E'd`.
pub const EDP: usize = 2;
/// `psi_kq`.
pub const PSIKQ: usize = 3;
/// Speed deviation.
pub const DW: usize = 4;
/// Rotor angle.
pub const DELTA: usize = 5;
/// Number of states.
pub const N_STATES: usize = 6;

/// Modelling choices where PSS/E and other simulators differ.
///
/// PSS/E (as the PSS/E-verified OpenIPSL GENROU also has it) leaves speed out of the stator
/// equations and divides mechanical power by speed to get torque:
/// `2H ddw/dt = (Pm - D dw)/(1 + dw) - Te`. ANDES keeps speed out of both:
/// `2H ddw/dt = Pm - Te - D dw`. On the 300-bus bus-3 fault the torque conversion is worth up
/// to 2.1 deg of relative rotor angle on the 1930 MW unit 10010 during the first back swing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GenrouForm {
    /// Multiply the sub-transient flux by speed in the stator voltage (PSS/E: no).
    pub speed_voltage: bool,
    /// Convert mechanical power to torque by dividing by speed (PSS/E: yes).
    pub torque_from_power: bool,
}

impl GenrouForm {
    /// PSS/E's forms (the default).
    pub const PSSE: GenrouForm = GenrouForm {
        speed_voltage: false,
        torque_from_power: true,
    };
    /// ANDES's forms: no speed in the stator, `M dw/dt = Pm - Te - D dw`.
    pub const ANDES: GenrouForm = GenrouForm {
        speed_voltage: false,
        torque_from_power: false,
    };
}

/// A GENROU unit with precomputed constants.
#[derive(Debug, Clone)]
pub struct Genrou {
    /// DYR parameters.
    pub data: GenrouData,
    /// Stator resistance (`ZR` of the generator record), pu on MBASE.
    pub ra: f64,
    /// Source impedance `R_a + j X''d`, pu on MBASE.
    pub z_pp: C64,
    y_pp: C64,
    sat: QuadraticSaturation,
    gd1: f64,
    gq1: f64,
    gd2: f64,
    gq2: f64,
    kq_sat: f64,
    omega_s: f64,
    form: GenrouForm,
    /// Reciprocal time constants and `1 / 2H`: the derivatives run twice per step for every
    /// machine, and a multiplication costs a fraction of a division.
    inv_tdo_p: f64,
    inv_tdo_pp: f64,
    inv_tqo_p: f64,
    inv_tqo_pp: f64,
    inv_2h: f64,
    /// Reactance differences and `1 - g` factors the hot paths use (the same values they
    /// would compute).
    xd_minus_xdp: f64,
    xdp_minus_xl: f64,
    xq_minus_xqp: f64,
    xqp_minus_xl: f64,
    one_minus_gd1: f64,
    one_minus_gq1: f64,
}

impl Genrou {
    /// Validates the data and precomputes constants.
    ///
    /// # Errors
    /// The offending parameter and why.
    pub fn new(
        data: &GenrouData,
        ra: f64,
        base_frequency_hz: f64,
        form: GenrouForm,
    ) -> Result<Genrou, String> {
        let p = data;
        for (name, v) in [
            ("T'do", p.tdo_p),
            ("T''do", p.tdo_pp),
            ("T'qo", p.tqo_p),
            ("T''qo", p.tqo_pp),
            ("H", p.h),
        ] {
            if !(v > 0.0) {
                return Err(format!("{name} must be positive, got {v}"));
            }
        }
        if !(p.xd_p > p.xl && p.xq_p > p.xl) {
            return Err(format!(
                "X'd ({}) and X'q ({}) must exceed Xl ({})",
                p.xd_p, p.xq_p, p.xl
            ));
        }
        if !(p.xd_pp >= p.xl && p.xd_pp <= p.xd_p && p.xd_pp <= p.xq_p) {
            return Err(format!(
                "X''d ({}) must lie between Xl ({}) and X'd, X'q",
                p.xd_pp, p.xl
            ));
        }
        if !(p.xd > p.xl) {
            return Err(format!("Xd ({}) must exceed Xl ({})", p.xd, p.xl));
        }
        let sat = QuadraticSaturation::through(1.0, p.s10, 1.2, p.s12)?;
        let x_pp = p.xd_pp;
        Ok(Genrou {
            data: p.clone(),
            ra,
            z_pp: C64::new(ra, x_pp),
            y_pp: C64::new(1.0, 0.0) / C64::new(ra, x_pp),
            sat,
            gd1: (x_pp - p.xl) / (p.xd_p - p.xl),
            gq1: (x_pp - p.xl) / (p.xq_p - p.xl),
            gd2: (p.xd_p - x_pp) / ((p.xd_p - p.xl) * (p.xd_p - p.xl)),
            gq2: (p.xq_p - x_pp) / ((p.xq_p - p.xl) * (p.xq_p - p.xl)),
            kq_sat: (p.xq - p.xl) / (p.xd - p.xl),
            omega_s: 2.0 * std::f64::consts::PI * base_frequency_hz,
            form,
            inv_tdo_p: 1.0 / p.tdo_p,
            inv_tdo_pp: 1.0 / p.tdo_pp,
            inv_tqo_p: 1.0 / p.tqo_p,
            inv_tqo_pp: 1.0 / p.tqo_pp,
            inv_2h: 1.0 / (2.0 * p.h),
            xd_minus_xdp: p.xd - p.xd_p,
            xdp_minus_xl: p.xd_p - p.xl,
            xq_minus_xqp: p.xq - p.xq_p,
            xqp_minus_xl: p.xq_p - p.xl,
            one_minus_gd1: 1.0 - (x_pp - p.xl) / (p.xd_p - p.xl),
            one_minus_gq1: 1.0 - (x_pp - p.xl) / (p.xq_p - p.xl),
        })
    }

    #[inline(always)]
    fn fluxes(&self, x: &[f64]) -> (f64, f64) {
        let psi_d = self.gd1 * x[EQP] + self.one_minus_gd1 * x[PSIKD];
        let psi_q = -self.gq1 * x[EDP] + self.one_minus_gq1 * x[PSIKQ];
        (psi_d, psi_q)
    }

    /// The internal voltage `E''` as a network phasor, pu.
    #[inline(always)]
    pub fn e_pp(&self, x: &[f64]) -> C64 {
        self.source_and_rotation(x).0
    }

    /// `E''` and the rotation `j e^{-j delta}` (network to dq), computed together so a step
    /// needs one `sin_cos` per machine and stage.
    #[inline(always)]
    pub fn source_and_rotation(&self, x: &[f64]) -> (C64, C64) {
        let rot = super::rotation(x[DELTA]);
        (self.source_with_rotation(x, rot), rot)
    }

    /// `E''` for the rotation `rot` of the states' rotor angle.
    #[inline(always)]
    pub fn source_with_rotation(&self, x: &[f64], rot: C64) -> C64 {
        let (psi_d, psi_q) = self.fluxes(x);
        let speed = if self.form.speed_voltage {
            1.0 + x[DW]
        } else {
            1.0
        };
        C64::new(-psi_q, psi_d) * speed * rot.conj()
    }

    /// Initializes the states from the terminal voltage and the machine-base current
    /// (generator convention). Returns the states, the field voltage `Efd` and mechanical
    /// power `Pm` that hold them in equilibrium.
    pub fn initialize(&self, v: C64, i: C64) -> ([f64; N_STATES], f64, f64) {
        let p = &self.data;
        let x_pp = p.xd_pp;
        let e_pp = v + self.z_pp * i;
        let s = self.sat.factor(e_pp.norm());
        // Steady state: psi''q = -(Xq - X'') Iq / (1 + k S): the q axis lies along
        // V + (Ra + j Xq_s) I with Xq_s = X'' + (Xq - X'') / (1 + k S).
        let xq_s = x_pp + (p.xq - x_pp) / (1.0 + self.kq_sat * s);
        let delta = (v + C64::new(self.ra, xq_s) * i).arg();
        let i_dq = to_dq(i, delta);
        let e_dq = to_dq(e_pp, delta);
        let (id, iq) = (i_dq.re, i_dq.im);
        let psi_d = e_dq.im;
        let psi_q = -e_dq.re;
        let eqp = psi_d + (p.xd_p - x_pp) * id;
        let psikd = eqp - (p.xd_p - p.xl) * id;
        let edp = -psi_q - (p.xq_p - x_pp) * iq;
        let psikq = -edp - (p.xq_p - p.xl) * iq;
        let efd = eqp + (p.xd - p.xd_p) * id + s * psi_d;
        let pm = psi_d * iq - psi_q * id;
        ([eqp, psikd, edp, psikq, 0.0, delta], efd, pm)
    }

    /// The saturation factor `S(|psi''|)` for the states.
    #[inline(always)]
    pub fn saturation(&self, x: &[f64]) -> f64 {
        let (psi_d, psi_q) = self.fluxes(x);
        self.sat.factor((psi_d * psi_d + psi_q * psi_q).sqrt())
    }

    /// Stator current, fluxes, saturation and field current for terminal voltage `v`.
    #[inline(always)]
    pub fn electrical(&self, x: &[f64], v: C64) -> Electrical {
        let (e, rot) = self.source_and_rotation(x);
        self.electrical_with(x, v, e, rot, self.saturation(x))
    }

    /// [`Genrou::electrical`] with `E''`, the rotation and the saturation factor already
    /// known (the simulator computes them with the network's right-hand side, where their
    /// square root and division overlap with other work, instead of in the derivative chain).
    #[inline(always)]
    pub fn electrical_with(&self, x: &[f64], v: C64, e_pp: C64, rot: C64, sat: f64) -> Electrical {
        let i_dq = (e_pp - v) * self.y_pp * rot;
        let (id, iq) = (i_dq.re, i_dq.im);
        let (psi_d, psi_q) = self.fluxes(x);
        let xadifd = x[EQP]
            + self.xd_minus_xdp * (id - self.gd2 * (x[PSIKD] + self.xdp_minus_xl * id - x[EQP]))
            + sat * psi_d;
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

    /// Derivatives for the electrical quantities `el` (from [`Genrou::electrical`] at the same
    /// states), field voltage `efd` and mechanical power `pm` (pu on MBASE).
    #[inline(always)]
    pub fn derivatives(&self, x: &[f64], el: &Electrical, efd: f64, pm: f64, dx: &mut [f64]) {
        let p = &self.data;
        let (id, iq) = (el.id, el.iq);
        dx[EQP] = (efd - el.xadifd) * self.inv_tdo_p;
        dx[PSIKD] = (x[EQP] - x[PSIKD] - self.xdp_minus_xl * id) * self.inv_tdo_pp;
        dx[EDP] = (-x[EDP]
            + self.xq_minus_xqp * (iq - self.gq2 * (x[PSIKQ] + self.xqp_minus_xl * iq + x[EDP]))
            + el.sat * self.kq_sat * el.psi_q)
            * self.inv_tqo_p;
        dx[PSIKQ] = (-x[EDP] - x[PSIKQ] - self.xqp_minus_xl * iq) * self.inv_tqo_pp;
        let dw = x[DW];
        dx[DW] = (self.form.mechanical_torque(pm, p.d, dw) - el.te) * self.inv_2h;
        dx[DELTA] = self.omega_s * dw;
    }
}

/// Electrical quantities of a sub-transient machine at one instant (machine base).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Electrical {
    /// d-axis stator current.
    pub id: f64,
    /// q-axis stator current.
    pub iq: f64,
    /// d-axis sub-transient flux.
    pub psi_d: f64,
    /// q-axis sub-transient flux.
    pub psi_q: f64,
    /// Saturation factor in force.
    pub sat: f64,
    /// Field current `Xad Ifd`, pu (what KC-type exciter limits use).
    pub xadifd: f64,
    /// Electrical (air-gap) torque.
    pub te: f64,
}

impl GenrouForm {
    /// Net accelerating mechanical torque for mechanical power `pm`, damping `d`, speed
    /// deviation `dw`.
    #[inline(always)]
    pub fn mechanical_torque(&self, pm: f64, d: f64, dw: f64) -> f64 {
        if self.torque_from_power {
            (pm - d * dw) / (1.0 + dw)
        } else {
            pm - d * dw
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit_10000() -> GenrouData {
        // 300-bus unit 10000: T'do 4.75, T''do .06, T'qo 1.5, T''qo .21, H 5.016, D 0, Xd 1.25,
        // Xq 1.22, X'd .232, X'q .715, X''d .12, Xl .119, S(1.0) .279, S(1.2) .886.
        GenrouData {
            tdo_p: 4.75,
            tdo_pp: 0.06,
            tqo_p: 1.5,
            tqo_pp: 0.21,
            h: 5.016,
            d: 0.0,
            xd: 1.25,
            xq: 1.22,
            xd_p: 0.232,
            xq_p: 0.715,
            xd_pp: 0.12,
            xl: 0.119,
            s10: 0.279,
            s12: 0.886,
        }
    }

    #[test]
    fn initialization_is_an_equilibrium() {
        let g = Genrou::new(&unit_10000(), 0.0014, 60.0, GenrouForm::PSSE).unwrap();
        let v = C64::from_polar(1.02, 0.3);
        let s = C64::new(0.8, 0.35); // machine base
        let i = (s / v).conj();
        let (x, efd, pm) = g.initialize(v, i);
        let mut dx = [0.0; N_STATES];
        let out = g.electrical(&x, v);
        g.derivatives(&x, &out, efd, pm, &mut dx);
        assert!(
            (out.xadifd - efd).abs() < 1e-12,
            "field current equals Efd in steady state"
        );
        for (k, d) in dx.iter().enumerate() {
            assert!(d.abs() < 1e-12, "state {k}: derivative {d}");
        }
        // Air-gap power is terminal power plus copper loss.
        assert!((pm - (s.re + 0.0014 * i.norm_sqr())).abs() < 1e-12);
        assert!((out.te - pm).abs() < 1e-12);
        // The Norton current reproduces the terminal current.
        assert!(((g.e_pp(&x) - v) / g.z_pp - i).norm() < 1e-12);
    }

    #[test]
    fn unsaturated_field_voltage_by_hand() {
        // Without saturation, resistance and with X'q = Xq... a classic check: Efd equals
        // |V + j Xq I| projected, i.e. E_q = Xd Id + |V + j Xq I| - Xq Id... at unity voltage,
        // 1 pu current in phase: V = 1, I = 1, Xd = Xq = 1.25: E = 1 + j1.25, delta = 51.34 deg,
        // Id = |I| sin(delta) = 0.7809, Efd = |E| + (Xd - Xq) Id = 1.6008.
        let mut d = unit_10000();
        d.s10 = 0.0;
        d.s12 = 0.0;
        d.xq = 1.25;
        let g = Genrou::new(&d, 0.0, 60.0, GenrouForm::PSSE).unwrap();
        let (x, efd, pm) = g.initialize(C64::new(1.0, 0.0), C64::new(1.0, 0.0));
        assert!(
            (x[DELTA].to_degrees() - 51.340_19).abs() < 1e-4,
            "{}",
            x[DELTA].to_degrees()
        );
        assert!((efd - 1.600_78).abs() < 1e-4, "{efd}");
        assert!((pm - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rejects_bad_data() {
        let mut d = unit_10000();
        d.h = 0.0;
        assert!(Genrou::new(&d, 0.0, 60.0, GenrouForm::PSSE)
            .unwrap_err()
            .contains("H"));
        let mut d = unit_10000();
        d.xl = 0.3;
        assert!(Genrou::new(&d, 0.0, 60.0, GenrouForm::PSSE).is_err());
    }
}
