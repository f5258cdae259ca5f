//! Recording a trajectory: the samples `fidvr simulate` writes (every bus voltage and every
//! machine's speed and angle at every integration step) and what its summary reports of them
//! (the lowest energized bus voltage, the largest change from the first sample). A plain
//! simulation records through [`Simulator::run`]'s observer, an environment episode through
//! `FidvrEnv::step_observed`; both call [`Recorder::record`], so the two are one loop.

use super::Simulator;

/// The lowest voltage of a recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LowestVoltage {
    /// Magnitude, pu (infinite before any energized bus was recorded).
    pub pu: f64,
    /// Bus index (network order).
    pub bus_idx: usize,
    /// Time of the sample, s.
    pub time_s: f64,
}

/// A trajectory, one sample per [`Recorder::record`].
#[derive(Debug, Clone)]
pub struct Recorder {
    n_buses: usize,
    n_machines: usize,
    times: Vec<f64>,
    voltages: Vec<f32>,
    machines: Vec<f64>,
    lowest: LowestVoltage,
    /// The first sample's voltage magnitudes and machine speeds, and per bus and machine the
    /// largest change from them so far (full precision, unlike the stored voltages).
    first_voltage: Vec<f64>,
    first_speed: Vec<f64>,
    voltage_change: Vec<f64>,
    speed_change: Vec<f64>,
}

impl Recorder {
    /// An empty recording of `sim`'s buses and machines, with room for `samples` samples.
    pub fn new(sim: &Simulator, samples: usize) -> Recorder {
        let n_buses = sim.network().n_buses();
        let n_machines = sim.n_machines();
        Recorder {
            n_buses,
            n_machines,
            times: Vec::with_capacity(samples),
            voltages: Vec::with_capacity(samples * n_buses),
            machines: Vec::with_capacity(samples * 2 * n_machines),
            lowest: LowestVoltage {
                pu: f64::INFINITY,
                bus_idx: 0,
                time_s: 0.0,
            },
            first_voltage: Vec::new(),
            first_speed: Vec::new(),
            voltage_change: vec![0.0; n_buses],
            speed_change: vec![0.0; n_machines],
        }
    }

    /// Takes a sample of `sim`'s present state.
    ///
    /// # Panics
    /// `sim` has other buses or machines than the one the recording was made for.
    #[track_caller]
    pub fn record(&mut self, sim: &Simulator) {
        let v = sim.voltages();
        assert_eq!(v.len(), self.n_buses, "a recording of another network");
        assert_eq!(sim.n_machines(), self.n_machines, "another set of machines");
        let t = sim.time();
        let first = self.times.is_empty();
        self.times.push(t);
        for (i, v) in v.iter().enumerate() {
            let m = v.norm();
            self.voltages.push(m as f32);
            if m < self.lowest.pu && sim.network().is_energized(i) {
                self.lowest = LowestVoltage {
                    pu: m,
                    bus_idx: i,
                    time_s: t,
                };
            }
            if first {
                self.first_voltage.push(m);
            } else {
                let d = (m - self.first_voltage[i]).abs();
                if d > self.voltage_change[i] {
                    self.voltage_change[i] = d;
                }
            }
        }
        for k in 0..self.n_machines {
            let (w, delta) = sim.machine_speed_angle(k);
            self.machines.push(w);
            self.machines.push(delta.to_degrees());
            if first {
                self.first_speed.push(w);
            } else {
                let d = (w - self.first_speed[k]).abs();
                if d > self.speed_change[k] {
                    self.speed_change[k] = d;
                }
            }
        }
    }

    /// Buses per sample.
    pub fn n_buses(&self) -> usize {
        self.n_buses
    }

    /// Machines per sample.
    pub fn n_machines(&self) -> usize {
        self.n_machines
    }

    /// Sample times, s.
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Bus voltage magnitudes, pu: `n_buses` per sample, in network order (single
    /// precision, enough for six decimals).
    pub fn voltages(&self) -> &[f32] {
        &self.voltages
    }

    /// Per sample and machine: speed (pu) and rotor angle (degrees).
    pub fn machines(&self) -> &[f64] {
        &self.machines
    }

    /// The lowest energized bus voltage over all samples.
    pub fn lowest_voltage(&self) -> LowestVoltage {
        self.lowest
    }

    /// The largest change of a voltage magnitude from the first sample among `buses` (bus
    /// indices): the change, pu, and its bus (`None` for no buses).
    pub fn largest_voltage_change(&self, buses: &[usize]) -> Option<(f64, usize)> {
        largest(buses.iter().map(|&i| (self.voltage_change[i], i)))
    }

    /// The largest change of a machine speed from the first sample: the change, pu, and the
    /// machine's index (`None` without machines).
    pub fn largest_speed_change(&self) -> Option<(f64, usize)> {
        largest(self.speed_change.iter().copied().zip(0..))
    }
}

/// The first of the largest.
fn largest(values: impl Iterator<Item = (f64, usize)>) -> Option<(f64, usize)> {
    values.fold(None, |best, (d, k)| match best {
        Some((b, _)) if d <= b => best,
        _ => Some((d, k)),
    })
}
