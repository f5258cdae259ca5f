//! The machines with their exciters and governors: state layout, derivatives and control
//! limits.

use num_complex::Complex64 as C64;

use super::units::{Exciter, Governor, MachineModel};
use crate::models::genrou::Electrical;

/// One generating unit: machine model, optional exciter and governor, and where their states
/// sit in the state vector.
#[derive(Debug, Clone)]
pub(super) struct Machine {
    /// Position in `Machines::units`.
    pub(super) index: usize,
    pub(super) name: String,
    pub(super) bus: usize,
    pub(super) number: u32,
    pub(super) id: String,
    pub(super) model: MachineModel,
    pub(super) exciter: Option<Exciter>,
    pub(super) governor: Option<Governor>,
    /// Offsets of the machine, exciter and governor states in the state vector.
    pub(super) x_gen: usize,
    pub(super) x_exc: usize,
    pub(super) x_gov: usize,
    /// One past the machine's last state (its states are `x_gen..x_end`).
    pub(super) x_end: usize,
    /// Norton admittance, system base.
    pub(super) y_norton: C64,
    pub(super) efd0: f64,
    pub(super) pm0: f64,
    pub(super) in_service: bool,
}

/// All units, with what their evaluation caches.
#[derive(Debug, Clone, Default)]
pub(super) struct Machines {
    pub(super) units: Vec<Machine>,
    /// Limited control states with constant limits (state index, lower, upper), and the
    /// machines whose exciter limits move with the operating point.
    pub(super) fixed_limits: Vec<(usize, f64, f64)>,
    pub(super) moving_limits: Vec<usize>,
    /// Per machine: internal source voltage, rotation and saturation factor for the states
    /// of the last network solve (every derivative evaluation follows a network solve at the
    /// same states).
    pub(super) sources: Vec<(C64, C64, f64)>,
}

impl Machines {
    /// The sources for states `x`; with `near = Some(x0)`, `x`'s rotor angles are close to
    /// those of `x0`, whose rotations are cached: they are turned (cheaper than `sin_cos`).
    #[inline]
    pub(super) fn update_sources(&mut self, x: &[f64], near: Option<&[f64]>) {
        match near {
            Some(x0) => {
                for (m, src) in self.units.iter().zip(self.sources.iter_mut()) {
                    let (_, delta0) = m.model.speed_angle(&x0[m.x_gen..m.x_end]);
                    *src = m.model.source_near(&x[m.x_gen..m.x_end], delta0, src.1);
                }
            }
            None => {
                for (m, src) in self.units.iter().zip(self.sources.iter_mut()) {
                    *src = m.model.source(&x[m.x_gen..m.x_end]);
                }
            }
        }
    }

    /// The generators' Norton currents of the present sources into `rhs` (zero at machine
    /// buses without a unit in service; other entries untouched).
    #[inline]
    pub(super) fn norton_currents(&self, rhs: &mut [C64]) {
        for m in &self.units {
            rhs[m.bus] = C64::new(0.0, 0.0);
        }
        for (m, &(e, _, _)) in self.units.iter().zip(&self.sources) {
            if m.in_service {
                rhs[m.bus] += e * m.y_norton;
            }
        }
    }

    /// Field voltage, mechanical power and electrical quantities of a machine at states `x`
    /// and voltages `v`.
    #[inline(always)]
    pub(super) fn controls(&self, m: &Machine, x: &[f64], v: &[C64]) -> (f64, f64, Electrical) {
        let v = v[m.bus];
        let xg = &x[m.x_gen..m.x_gen + m.model.n_states()];
        let (e, rot, sat) = self.sources[m.index];
        let el = m.model.electrical_with(xg, v, e, rot, sat);
        let (dw, _) = m.model.speed_angle(xg);
        let efd = match &m.exciter {
            Some(e) => e.efd(&x[m.x_exc..m.x_gov], v.norm_sqr().sqrt(), el.xadifd),
            None => m.efd0,
        };
        let pm = match &m.governor {
            Some(g) => g.pm(&x[m.x_gov..m.x_gov + g.n_states()], dw),
            None => m.pm0,
        };
        (efd, pm, el)
    }

    /// Derivatives of all states for `x` with the network voltages `v`.
    #[inline]
    pub(super) fn derivatives(&self, x: &[f64], v: &[C64], dx: &mut [f64]) {
        for m in &self.units {
            self.machine_derivatives(m, x, v, dx);
        }
    }

    /// The derivatives of one machine's states (machine, exciter, governor).
    #[inline(always)]
    fn machine_derivatives(&self, m: &Machine, x: &[f64], v: &[C64], dx: &mut [f64]) {
        if !m.in_service {
            // A tripped machine keeps its states frozen, its controls' included.
            dx[m.x_gen..m.x_end].iter_mut().for_each(|d| *d = 0.0);
            return;
        }
        let n_gen = m.model.n_states();
        let (efd, pm, el) = self.controls(m, x, v);
        let v = v[m.bus];
        let xg = &x[m.x_gen..m.x_gen + n_gen];
        m.model
            .derivatives(xg, v, &el, efd, pm, &mut dx[m.x_gen..m.x_gen + n_gen]);
        if let Some(e) = &m.exciter {
            debug_assert_eq!(m.x_gov - m.x_exc, e.n_states());
            e.derivatives(
                &x[m.x_exc..m.x_gov],
                v.norm_sqr().sqrt(),
                el.xadifd,
                &mut dx[m.x_exc..m.x_gov],
            );
        }
        if let Some(g) = &m.governor {
            let (dw, _) = m.model.speed_angle(xg);
            g.derivatives(&x[m.x_gov..m.x_end], dw, &mut dx[m.x_gov..m.x_end]);
        }
    }

    /// Clamps the limited states of one machine's exciter with limits that move (EXST1).
    fn machine_limits(m: &Machine, x: &mut [f64], v: &[C64]) {
        if let Some(e) = &m.exciter {
            let v = v[m.bus];
            let ifd = if e.uses_field_current() {
                m.model
                    .electrical(&x[m.x_gen..m.x_gen + m.model.n_states()], v)
                    .xadifd
            } else {
                0.0
            };
            e.enforce_limits(&mut x[m.x_exc..m.x_gov], v.norm_sqr().sqrt(), ifd);
        }
    }

    /// Clamps the limited states of all machines' controls: the constant limits from one
    /// flat list, the others (EXST1's) machine by machine.
    #[inline]
    pub(super) fn enforce_limits(&self, x: &mut [f64], v: &[C64]) {
        for &(k, lo, hi) in &self.fixed_limits {
            x[k] = x[k].clamp(lo, hi);
        }
        for &i in &self.moving_limits {
            Self::machine_limits(&self.units[i], x, v);
        }
    }

    /// Builds the limit lists of [`Machines::enforce_limits`] (after initialization, which
    /// may relax limits).
    pub(super) fn collect_limits(&mut self) {
        self.fixed_limits.clear();
        self.moving_limits.clear();
        for (i, m) in self.units.iter().enumerate() {
            if let Some(e) = &m.exciter {
                match e.fixed_limit() {
                    Some((k, lo, hi)) => self.fixed_limits.push((m.x_exc + k, lo, hi)),
                    None => self.moving_limits.push(i),
                }
            }
            if let Some((k, lo, hi)) = m.governor.as_ref().and_then(|g| g.fixed_limit()) {
                self.fixed_limits.push((m.x_gov + k, lo, hi));
            }
        }
    }

    /// The unit a state index belongs to, with the part (machine, exciter, governor) and the
    /// state's position in it.
    pub(super) fn owner(&self, k: usize) -> Option<(&Machine, &'static str, usize)> {
        let m = self.units.iter().rev().find(|m| m.x_gen <= k)?;
        let (part, start) = if k >= m.x_gov {
            ("governor", m.x_gov)
        } else if k >= m.x_exc {
            ("exciter", m.x_exc)
        } else {
            ("machine", m.x_gen)
        };
        Some((m, part, k - start))
    }
}
