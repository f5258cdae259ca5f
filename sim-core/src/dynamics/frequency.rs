//! Bus-frequency estimation: the angle of a bus voltage differenced over each step and
//! filtered, for tracked buses and for the A/C motors' own frequency dependence.

use num_complex::Complex64 as C64;

/// Time constant of the bus-frequency measurement filter, s.
pub const BUS_FREQUENCY_FILTER_S: f64 = 0.02;

/// The frequency estimates of the tracked buses.
#[derive(Debug, Clone, Default)]
pub(super) struct TrackedBuses {
    /// Bus indices.
    pub(super) buses: Vec<usize>,
    /// Their voltages at the last step.
    pub(super) phasor: Vec<C64>,
    /// Filtered frequency, pu.
    pub(super) freq: Vec<f64>,
}

impl TrackedBuses {
    /// One step of `h` s ending at voltages `v` (`event`: the step began with an event).
    #[inline]
    pub(super) fn update(&mut self, v: &[C64], filter: &FrequencyFilter) {
        for (k, &i) in self.buses.iter().enumerate() {
            filter.update(v[i], &mut self.phasor[k], &mut self.freq[k]);
        }
    }

    /// Restarts every estimate at nominal frequency from voltages `v`.
    pub(super) fn restart(&mut self, v: &[C64]) {
        for (k, &b) in self.buses.iter().enumerate() {
            self.phasor[k] = v[b];
            self.freq[k] = 1.0;
        }
    }
}

/// `arg(p)`: for the small angles of one step's phase change (|arg| below 0.01 rad) from the
/// series of `atan(im / re)` (truncation below 1e-19), which costs a division instead of an
/// `atan2`; `atan2` otherwise.
#[inline]
fn small_angle(p: C64) -> f64 {
    if p.re > 0.0 && p.im.abs() <= 0.01 * p.re {
        let t = p.im / p.re;
        let t2 = t * t;
        t * (1.0 - t2 * (1.0 / 3.0 - t2 * (1.0 / 5.0 - t2 * (1.0 / 7.0))))
    } else {
        p.arg()
    }
}

/// One step of the bus-frequency estimates: the angle difference over the step, filtered.
/// A step that began with an event holds the estimates (the switching jump of the angle is
/// not a frequency).
#[derive(Debug, Clone, Copy)]
pub(super) struct FrequencyFilter {
    /// Filter factor `h / (T + h)` and `1 / (w_s h)`, computed once per step.
    gain: f64,
    per_radian: f64,
    event: bool,
}

impl FrequencyFilter {
    #[inline]
    pub(super) fn new(base_frequency_hz: f64, h: f64, event: bool) -> Self {
        let omega_s = 2.0 * std::f64::consts::PI * base_frequency_hz;
        FrequencyFilter {
            gain: h / (BUS_FREQUENCY_FILTER_S + h),
            per_radian: 1.0 / (omega_s * h),
            event,
        }
    }

    /// Updates the estimate `freq` (pu) for bus voltage `v`, with `last` the voltage at the
    /// end of the previous step. The angle step is `arg(v conj(last))`, which needs no
    /// unwrapping (it lies in (-pi, pi]).
    #[inline]
    pub(super) fn update(&self, v: C64, last: &mut C64, freq: &mut f64) {
        let d = small_angle(v * last.conj());
        *last = v;
        if !self.event {
            let raw = 1.0 + d * self.per_radian;
            *freq += self.gain * (raw - *freq);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_angle_matches_atan2() {
        for &a in &[0.0, 1e-7, -3e-4, 0.004, -0.0099, 0.01, 0.2, -2.5, 3.1] {
            let p = C64::from_polar(1.3, a);
            let got = small_angle(p);
            assert!(
                (got - p.arg()).abs() < 2e-17_f64.max(4.0 * f64::EPSILON * a.abs()),
                "{a}"
            );
        }
        assert_eq!(small_angle(C64::new(0.0, 0.0)), 0.0);
        assert_eq!(small_angle(C64::new(-1.0, 0.0)), std::f64::consts::PI);
    }

    #[test]
    fn a_steady_rotation_reads_as_its_frequency() {
        // 60 Hz base; the phasor turns by 2 pi * 0.6 Hz * h per step: 1.01 pu after the filter
        // has settled (hand value: 1 + 0.6 / 60).
        let h = 1.0 / 240.0;
        let f = FrequencyFilter::new(60.0, h, false);
        let step = 2.0 * std::f64::consts::PI * 0.6 * h;
        let (mut last, mut freq) = (C64::new(1.0, 0.0), 1.0);
        for k in 1..=2400 {
            f.update(C64::from_polar(1.0, step * k as f64), &mut last, &mut freq);
        }
        assert!((freq - 1.01).abs() < 1e-12, "{freq}");
        // A step that began with an event holds the estimate.
        let held = FrequencyFilter::new(60.0, h, true);
        held.update(C64::new(0.0, 1.0), &mut last, &mut freq);
        assert!((freq - 1.01).abs() < 1e-12);
    }
}
