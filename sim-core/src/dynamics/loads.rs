//! Loads in the simulation: the static loads' voltage dependence, load shedding, and the A/C
//! motors, and how each enters the network solution as an injection ("slot").

use num_complex::Complex64 as C64;

use super::frequency::FrequencyFilter;
use super::Simulator;
use crate::models::ac_motor::{AcMotor, AcMotorState, LagFactors};

/// A single-phase A/C motor (motor D) on the network.
#[derive(Debug, Clone)]
pub(super) struct MotorUnit {
    pub(super) bus: usize,
    pub(super) model: AcMotor,
    /// Motor base over system base.
    pub(super) ratio: f64,
    /// Stall admittance on the system base: the part that lives in the matrix.
    pub(super) y_stall: C64,
    pub(super) state: AcMotorState,
    pub(super) state0: AcMotorState,
    /// Lag factors for a full step.
    pub(super) lags: LagFactors,
    /// Bus-frequency estimate: the bus voltage at the last step and the filtered frequency, pu.
    pub(super) freq_phasor: C64,
    pub(super) freq: f64,
}

/// The loads, bus by bus, and the motors.
///
/// The voltage-dependent currents that are not in the matrix are the network iteration's
/// slots, in this order: motors, then buses with constant-current or constant-power load,
/// then buses whose impedance load is partly shed.
#[derive(Debug, Clone)]
pub(super) struct Loads {
    /// Per bus: the load admittance placed in the matrix.
    pub(super) y: Vec<C64>,
    /// Per bus: constant-current load (S at 1 pu) and constant-power load, pu.
    pub(super) i: Vec<C64>,
    pub(super) p: Vec<C64>,
    /// Buses with constant-current or constant-power load.
    pub(super) rhs_buses: Vec<usize>,
    /// Per bus: the fraction of the initial load in force.
    pub(super) factor: Vec<f64>,
    /// Buses whose static load is partly shed (their impedance share goes back through the
    /// right-hand side).
    pub(super) shed_buses: Vec<usize>,
    pub(super) motors: Vec<MotorUnit>,
    /// Below this voltage, pu, constant-current and constant-power parts act as impedances.
    pub(super) breakpoint_pu: f64,
}

impl Loads {
    /// Number of slots.
    #[inline]
    pub(super) fn n_slots(&self) -> usize {
        self.motors.len() + self.rhs_buses.len() + self.shed_buses.len()
    }

    /// Whether the network solution needs the right-hand-side iteration (anything whose
    /// current depends on the voltage and is not in the matrix).
    #[inline]
    pub(super) fn iterates(&self) -> bool {
        !self.shed_buses.is_empty() || !self.rhs_buses.is_empty() || !self.motors.is_empty()
    }

    /// The voltage-dependent injections at voltages `v`, slot by slot.
    #[inline]
    pub(super) fn injections(&self, v: &[C64], out: &mut [C64]) {
        for (k, o) in out.iter_mut().enumerate() {
            *o = self.slot_injection(k, v[self.slot_bus(k)]);
        }
    }

    /// The injection of slot `k` at its bus voltage `vi`.
    #[inline]
    pub(super) fn slot_injection(&self, k: usize, vi: C64) -> C64 {
        let (nm, nl) = (self.motors.len(), self.rhs_buses.len());
        let v2 = vi.norm_sqr();
        let vm = v2.sqrt();
        if k < nm {
            let m = &self.motors[k];
            // The matrix draws the stall current of the whole motor; give back the
            // difference to what the motor draws in its present state. The drawn current
            // conj(S / V) is written conj(S) V / |V|^2: one real division instead of two.
            let s = m.model.power(&m.state, vm, m.freq - 1.0) * m.ratio;
            let mut i = m.y_stall * vi;
            if vm > 0.0 {
                i -= s.conj() * vi * (1.0 / v2);
            }
            i
        } else if k < nm + nl {
            let b = self.rhs_buses[k - nm];
            let vb = self.breakpoint_pu;
            // Drawn power of the constant-current and constant-power parts; below the
            // breakpoint both fall off as impedances.
            let s = if vm >= vb {
                self.i[b] * vm + self.p[b]
            } else {
                let r = vm / vb;
                (self.i[b] * vb + self.p[b]) * r * r
            };
            if vm > 0.0 {
                -(s * self.factor[b] / vi).conj()
            } else {
                C64::new(0.0, 0.0)
            }
        } else {
            let b = self.shed_buses[k - nm - nl];
            // The matrix holds the full impedance load; give back the shed share.
            self.y[b] * (1.0 - self.factor[b]) * vi
        }
    }

    /// The bus of slot `k`.
    #[inline]
    pub(super) fn slot_bus(&self, k: usize) -> usize {
        let (nm, nl) = (self.motors.len(), self.rhs_buses.len());
        if k < nm {
            self.motors[k].bus
        } else if k < nm + nl {
            self.rhs_buses[k - nm]
        } else {
            self.shed_buses[k - nm - nl]
        }
    }

    /// The motors' frequency estimates and discrete logic after an accepted step of `h` s
    /// (`full`: a whole step, whose lag factors are precomputed) ending at voltages `v`.
    #[inline]
    pub(super) fn update_motors(
        &mut self,
        v: &[C64],
        filter: &FrequencyFilter,
        h: f64,
        full: bool,
    ) {
        for m in &mut self.motors {
            let vb = v[m.bus];
            filter.update(vb, &mut m.freq_phasor, &mut m.freq);
            let lags = if full { m.lags } else { m.model.lag_factors(h) };
            m.model
                .update_with(&mut m.state, vb.norm_sqr().sqrt(), &lags, m.freq - 1.0);
        }
    }

    /// Back to the initial load: nothing shed, motors in their initial states.
    pub(super) fn reset(&mut self) {
        for m in &mut self.motors {
            m.state.clone_from(&m.state0);
            m.freq = 1.0;
        }
        self.factor.iter_mut().for_each(|f| *f = 1.0);
        self.shed_buses.clear();
    }
}

impl Simulator {
    /// Sets the remaining fraction of the initial load at bus index `i` (1 = all of it; 0.8
    /// after shedding 20 %): static part and motors alike. Takes effect at once: the next step
    /// starts by re-solving the network with the states frozen.
    pub fn set_load_fraction(&mut self, i: usize, fraction: f64) {
        let f = fraction.max(0.0);
        let loads = &mut self.loads;
        loads.factor[i] = f;
        let listed = loads.shed_buses.contains(&i);
        if f != 1.0 && !listed && loads.y[i] != C64::new(0.0, 0.0) {
            loads.shed_buses.push(i);
            if !self.matrix.lu.in_partial_pattern(i, i) {
                self.set_partial_pattern();
            }
        } else if f == 1.0 && listed {
            loads.shed_buses.retain(|&b| b != i);
        }
        for m in &mut self.loads.motors {
            if m.bus == i {
                m.state.fon = f;
            }
        }
        self.resolve_pending = true;
        self.scheduled_only = false;
    }

    /// Remaining load fraction at bus index `i`.
    pub fn load_fraction(&self, i: usize) -> f64 {
        self.loads.factor[i]
    }

    /// Number of A/C motors.
    pub fn n_motors(&self) -> usize {
        self.loads.motors.len()
    }

    /// Bus index and state of the `k`-th motor.
    pub fn motor(&self, k: usize) -> (usize, &AcMotorState) {
        let m = &self.loads.motors[k];
        (m.bus, &m.state)
    }

    /// Present demand of the `k`-th motor, MW + j Mvar.
    pub fn motor_power_mva(&self, k: usize) -> C64 {
        let m = &self.loads.motors[k];
        let v = self.v[m.bus].norm();
        m.model.power(&m.state, v, m.freq - 1.0) * (m.ratio * self.net.sbase_mva)
    }
}
