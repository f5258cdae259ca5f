//! Dispatch over the machine, exciter and governor models: one enum each, so the simulator
//! loops over plain data without trait objects.

use num_complex::Complex64 as C64;

use crate::case::dyr::{DynModel, DynRecord};
use crate::models::genrou::{Electrical, Genrou, GenrouForm};
use crate::models::{
    esst1a, exdc1, exst1, gast, gencls, genrou, gensal, ieeeg1, ieeet1, ieesgo, sexs, tgov1,
};
use crate::models::{
    esst1a::Esst1a, exdc1::Exdc1, exst1::Exst1, gast::Gast, gencls::Gencls, gensal::Gensal,
    ieeeg1::Ieeeg1, ieeet1::Ieeet1, ieesgo::Ieesgo, sexs::Sexs, tgov1::Tgov1, InitIssue,
};

/// A machine model.
#[derive(Debug, Clone)]
pub(crate) enum MachineModel {
    Genrou(Genrou),
    Gensal(Gensal),
    Gencls(Gencls),
}

impl MachineModel {
    /// Builds the machine for a DYR record, if it is a machine model.
    pub(crate) fn from_record(
        rec: &DynRecord,
        zsource: (f64, f64),
        f_hz: f64,
        form: GenrouForm,
    ) -> Option<Result<MachineModel, String>> {
        Some(match &rec.model {
            DynModel::Genrou(d) => Genrou::new(d, zsource.0, f_hz, form).map(MachineModel::Genrou),
            DynModel::Gensal(d) => Gensal::new(d, zsource.0, f_hz, form).map(MachineModel::Gensal),
            DynModel::Gencls(d) => {
                Gencls::new(d, C64::new(zsource.0, zsource.1), f_hz).map(MachineModel::Gencls)
            }
            _ => return None,
        })
    }

    pub(crate) fn n_states(&self) -> usize {
        match self {
            MachineModel::Genrou(_) => genrou::N_STATES,
            MachineModel::Gensal(_) => gensal::N_STATES,
            MachineModel::Gencls(_) => gencls::N_STATES,
        }
    }

    /// Source impedance, machine base.
    pub(crate) fn z(&self) -> C64 {
        match self {
            MachineModel::Genrou(m) => m.z_pp,
            MachineModel::Gensal(m) => m.z_pp,
            MachineModel::Gencls(m) => m.z,
        }
    }

    /// Whether an exciter can drive it (GENCLS has no field).
    pub(crate) fn has_field(&self) -> bool {
        !matches!(self, MachineModel::Gencls(_))
    }

    /// Initial states, `Efd`, `Pm`.
    pub(crate) fn initialize(&mut self, v: C64, i: C64) -> (Vec<f64>, f64, f64) {
        match self {
            MachineModel::Genrou(m) => {
                let (x, efd, pm) = m.initialize(v, i);
                (x.to_vec(), efd, pm)
            }
            MachineModel::Gensal(m) => {
                let (x, efd, pm) = m.initialize(v, i);
                (x.to_vec(), efd, pm)
            }
            MachineModel::Gencls(m) => {
                let (x, pm) = m.initialize(v, i);
                (x.to_vec(), 0.0, pm)
            }
        }
    }

    /// Internal source voltage (network phasor), the rotation to dq and the saturation
    /// factor: what depends on the states alone.
    #[inline(always)]
    pub(crate) fn source(&self, x: &[f64]) -> (C64, C64, f64) {
        match self {
            MachineModel::Genrou(m) => {
                let (e, rot) = m.source_and_rotation(x);
                (e, rot, m.saturation(x))
            }
            MachineModel::Gensal(m) => {
                let (e, rot) = m.source_and_rotation(x);
                (e, rot, m.saturation(x))
            }
            MachineModel::Gencls(m) => (m.e(x), C64::new(0.0, 0.0), 0.0),
        }
    }

    /// [`MachineModel::source`] for states whose rotor angle is near `delta0`, whose rotation
    /// `rot0` is known (see [`crate::models::rotation_near`]).
    #[inline(always)]
    pub(crate) fn source_near(&self, x: &[f64], delta0: f64, rot0: C64) -> (C64, C64, f64) {
        match self {
            MachineModel::Genrou(m) => {
                let rot = crate::models::rotation_near(x[genrou::DELTA], delta0, rot0);
                (m.source_with_rotation(x, rot), rot, m.saturation(x))
            }
            MachineModel::Gensal(m) => {
                let rot = crate::models::rotation_near(x[gensal::DELTA], delta0, rot0);
                (m.source_with_rotation(x, rot), rot, m.saturation(x))
            }
            MachineModel::Gencls(_) => self.source(x),
        }
    }

    /// Speed deviation and rotor angle.
    #[inline(always)]
    pub(crate) fn speed_angle(&self, x: &[f64]) -> (f64, f64) {
        match self {
            MachineModel::Genrou(_) => (x[genrou::DW], x[genrou::DELTA]),
            MachineModel::Gensal(_) => (x[gensal::DW], x[gensal::DELTA]),
            MachineModel::Gencls(_) => (x[gencls::DW], x[gencls::DELTA]),
        }
    }

    /// Electrical quantities (GENCLS reports only its power as torque).
    #[inline(always)]
    pub(crate) fn electrical(&self, x: &[f64], v: C64) -> Electrical {
        let (e, rot, sat) = self.source(x);
        self.electrical_with(x, v, e, rot, sat)
    }

    /// Electrical quantities with the source, rotation and saturation of
    /// [`MachineModel::source`].
    #[inline(always)]
    pub(crate) fn electrical_with(
        &self,
        x: &[f64],
        v: C64,
        e: C64,
        rot: C64,
        sat: f64,
    ) -> Electrical {
        match self {
            MachineModel::Genrou(m) => m.electrical_with(x, v, e, rot, sat),
            MachineModel::Gensal(m) => m.electrical_with(x, v, e, rot, sat),
            MachineModel::Gencls(_) => Electrical::default(),
        }
    }

    #[inline(always)]
    pub(crate) fn derivatives(
        &self,
        x: &[f64],
        v: C64,
        el: &Electrical,
        efd: f64,
        pm: f64,
        dx: &mut [f64],
    ) {
        match self {
            MachineModel::Genrou(m) => m.derivatives(x, el, efd, pm, dx),
            MachineModel::Gensal(m) => m.derivatives(x, el, efd, pm, dx),
            MachineModel::Gencls(m) => {
                m.derivatives(x, v, pm, dx);
            }
        }
    }
}

/// An excitation system.
#[derive(Debug, Clone)]
pub(crate) enum Exciter {
    Ieeet1(Ieeet1),
    Exst1(Exst1),
    Sexs(Sexs),
    Esst1a(Esst1a),
    Exdc1(Exdc1),
}

impl Exciter {
    pub(crate) fn from_record(rec: &DynRecord) -> Option<Result<Exciter, String>> {
        Some(match &rec.model {
            DynModel::Ieeet1(d) => Ieeet1::new(d).map(Exciter::Ieeet1),
            DynModel::Exst1(d) => Exst1::new(d).map(Exciter::Exst1),
            DynModel::Sexs(d) => Sexs::new(d).map(Exciter::Sexs),
            DynModel::Esst1a(d, _) => Esst1a::new(d).map(Exciter::Esst1a),
            DynModel::Exdc1(d) => Exdc1::new(d).map(Exciter::Exdc1),
            _ => return None,
        })
    }

    /// Whether the output limits depend on the machine's field current.
    pub(crate) fn uses_field_current(&self) -> bool {
        matches!(self, Exciter::Exst1(_) | Exciter::Esst1a(_))
    }

    pub(crate) fn n_states(&self) -> usize {
        match self {
            Exciter::Ieeet1(_) => ieeet1::N_STATES,
            Exciter::Exst1(_) => exst1::N_STATES,
            Exciter::Sexs(_) => sexs::N_STATES,
            Exciter::Esst1a(_) => esst1a::N_STATES,
            Exciter::Exdc1(_) => exdc1::N_STATES,
        }
    }

    pub(crate) fn initialize(
        &mut self,
        ec: f64,
        efd: f64,
        ifd: f64,
        relax: bool,
    ) -> (Vec<f64>, Option<InitIssue>) {
        match self {
            Exciter::Ieeet1(e) => {
                let (x, i) = e.initialize(ec, efd, relax);
                (x.to_vec(), i)
            }
            Exciter::Exst1(e) => {
                let (x, i) = e.initialize(ec, efd, ifd, relax);
                (x.to_vec(), i)
            }
            Exciter::Sexs(e) => {
                let (x, i) = e.initialize(ec, efd, relax);
                (x.to_vec(), i)
            }
            Exciter::Esst1a(e) => {
                let (x, i) = e.initialize(ec, efd, ifd, relax);
                (x.to_vec(), i)
            }
            Exciter::Exdc1(e) => {
                let (x, i) = e.initialize(ec, efd, relax);
                (x.to_vec(), i)
            }
        }
    }

    #[inline(always)]
    pub(crate) fn efd(&self, x: &[f64], ec: f64, ifd: f64) -> f64 {
        match self {
            Exciter::Ieeet1(e) => e.efd(x),
            Exciter::Exst1(e) => e.efd(x, ec, ifd),
            Exciter::Sexs(e) => e.efd(x, ec),
            Exciter::Esst1a(e) => e.efd(x, ec, ifd),
            Exciter::Exdc1(e) => e.efd(x),
        }
    }

    #[inline(always)]
    pub(crate) fn derivatives(&self, x: &[f64], ec: f64, ifd: f64, dx: &mut [f64]) {
        match self {
            Exciter::Ieeet1(e) => e.derivatives(x, ec, dx),
            Exciter::Exst1(e) => e.derivatives(x, ec, ifd, dx),
            Exciter::Sexs(e) => e.derivatives(x, ec, dx),
            Exciter::Esst1a(e) => e.derivatives(x, ec, ifd, dx),
            Exciter::Exdc1(e) => e.derivatives(x, ec, dx),
        }
    }

    /// The exciter's limited state when its limits are constants (every model but EXST1,
    /// whose limits move with the terminal voltage and field current): index within the
    /// exciter's states, lower and upper limit.
    pub(crate) fn fixed_limit(&self) -> Option<(usize, f64, f64)> {
        match self {
            Exciter::Ieeet1(e) => Some(e.limit()),
            Exciter::Exst1(_) => None,
            Exciter::Sexs(e) => Some(e.limit()),
            Exciter::Esst1a(e) => Some(e.limit()),
            Exciter::Exdc1(e) => Some(e.limit()),
        }
    }

    #[inline(always)]
    pub(crate) fn enforce_limits(&self, x: &mut [f64], ec: f64, ifd: f64) {
        match self {
            Exciter::Ieeet1(e) => e.enforce_limits(x),
            Exciter::Exst1(e) => e.enforce_limits(x, ec, ifd),
            Exciter::Sexs(e) => e.enforce_limits(x),
            Exciter::Esst1a(e) => e.enforce_limits(x),
            Exciter::Exdc1(e) => e.enforce_limits(x),
        }
    }
}

/// A turbine-governor.
#[derive(Debug, Clone)]
pub(crate) enum Governor {
    Tgov1(Tgov1),
    Ieeeg1(Ieeeg1),
    Ieesgo(Ieesgo),
    Gast(Gast),
}

impl Governor {
    pub(crate) fn from_record(rec: &DynRecord) -> Option<Result<Governor, String>> {
        Some(match &rec.model {
            DynModel::Tgov1(d) => Tgov1::new(d).map(Governor::Tgov1),
            DynModel::Ieeeg1(d, icons) => Ieeeg1::new(d, *icons).map(Governor::Ieeeg1),
            DynModel::Ieesgo(d) => Ieesgo::new(d).map(Governor::Ieesgo),
            DynModel::Gast(d) => Gast::new(d).map(Governor::Gast),
            _ => return None,
        })
    }

    pub(crate) fn n_states(&self) -> usize {
        match self {
            Governor::Tgov1(_) => tgov1::N_STATES,
            Governor::Ieeeg1(_) => ieeeg1::N_STATES,
            Governor::Ieesgo(_) => ieesgo::N_STATES,
            Governor::Gast(_) => gast::N_STATES,
        }
    }

    pub(crate) fn initialize(&mut self, pm: f64, relax: bool) -> (Vec<f64>, Option<InitIssue>) {
        match self {
            Governor::Tgov1(g) => {
                let (x, i) = g.initialize(pm, relax);
                (x.to_vec(), i)
            }
            Governor::Ieeeg1(g) => {
                let (x, i) = g.initialize(pm, relax);
                (x.to_vec(), i)
            }
            Governor::Ieesgo(g) => {
                let (x, i) = g.initialize(pm, relax);
                (x.to_vec(), i)
            }
            Governor::Gast(g) => {
                let (x, i) = g.initialize(pm, relax);
                (x.to_vec(), i)
            }
        }
    }

    #[inline(always)]
    pub(crate) fn pm(&self, x: &[f64], dw: f64) -> f64 {
        match self {
            Governor::Tgov1(g) => g.pm(x, dw),
            Governor::Ieeeg1(g) => g.pm(x, dw),
            Governor::Ieesgo(g) => g.pm(x, dw),
            Governor::Gast(g) => g.pm(x, dw),
        }
    }

    #[inline(always)]
    pub(crate) fn derivatives(&self, x: &[f64], dw: f64, dx: &mut [f64]) {
        match self {
            Governor::Tgov1(g) => g.derivatives(x, dw, dx),
            Governor::Ieeeg1(g) => g.derivatives(x, dw, dx),
            Governor::Ieesgo(g) => g.derivatives(x, dw, dx),
            Governor::Gast(g) => g.derivatives(x, dw, dx),
        }
    }

    /// The governor's limited state, if any: index within its states, lower and upper limit.
    pub(crate) fn fixed_limit(&self) -> Option<(usize, f64, f64)> {
        match self {
            Governor::Tgov1(g) => Some(g.limit()),
            Governor::Ieeeg1(g) => Some(g.limit()),
            Governor::Ieesgo(_) => None,
            Governor::Gast(g) => Some(g.limit()),
        }
    }
}
