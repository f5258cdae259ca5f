//! The single-phase A/C motor ("motor D" of the WECC composite load, PSS/E's LD1PAC /
//! ACMTBLU1 performance model): algebraic run and stall curves with a two-part state machine.
//!
//! Parts A (fraction `1 - Frst`, cannot restart) and B (`Frst`, restarts when the voltage
//! recovers) run on the curves below, stall together after the terminal voltage stays under
//! `Vstall` for `Tstall`, and are removed by thermal protection, a contactor acting on the
//! filtered voltage and an under-voltage relay. Per unit on the motor base
//! `MVA = P0_MW / CompLF`; `dv = V - Vbrk`, `df` the frequency deviation (pu):
//!
//! ```text
//! V >= Vbrk:              P = [P0 + Kp1 dv^Np1] (1 + CmpKpf df),  Q = [Q0 + Kq1 dv^Nq1] (1 + CmpKqf df)
//! Vstallbrk < V < Vbrk:   P = [P0 + Kp2 (-dv)^Np2] (1 + CmpKpf df), Q = [Q0 + Kq2 (-dv)^Nq2] (1 + CmpKqf df)
//! V <= Vstallbrk, stalled: P = Gstall V^2, Q = -Bstall V^2,     Gstall + j Bstall = 1 / (Rstall + j Xstall)
//! ```
//!
//! `P0`, `Q0` make the run curve pass through `P = CompLF`, `Q = CompLF tan(acos CompPF)` at the
//! initial voltage (GridPACK's convention; with `V0 = 1` it is the WECC specification's).
//! `Vstallbrk` is where the lower run branch meets the stall curve (searched upward from 0.4 pu
//! in 0.001 pu steps, capped at `Vstall`). Discrete logic runs once per accepted step:
//! - stall: a timer of `V < Vstall` stalls both parts after `Tstall`;
//! - restart: while B is stalled, a timer of `V > Vrst` restarts B after `Trst`;
//! - thermal: per part `theta' = (I^2 Rstall - theta)/Tth`; while stalled, the untripped fraction
//!   falls linearly from 1 at `Th1t` to 0 at `Th2t` and never rises again (latched);
//! - contactor, on the voltage filtered with `Tv`: below `Vc1off` the connected fraction falls
//!   to `(Vm - Vc2off)/(Vc1off - Vc2off)` (0 below `Vc2off`); above `Vc2on` it rises to
//!   `(Vm - Vc2on)/(Vc1on - Vc2on)` (1 above `Vc1on`): a hysteresis that only moves down on
//!   the way down and up on the way up;
//! - under-voltage relay: `Vm < UVtr1` for `Ttr1` (or `< UVtr2` for `Ttr2`) trips `Fuvr` for good.
//!
//! The network interface (used by the FIDVR environment) is the constant stall admittance in the
//! matrix plus a correction current, so state changes never refactorize; see
//! [`AcMotor::stall_admittance`] and [`AcMotor::power`].

use num_complex::Complex64 as C64;

use crate::case::dyr::AcMotor as AcMotorData;

/// Slack on timer comparisons: a delay that is a whole number of steps must expire on that
/// step, not one later because the step sum rounded down.
const TIMER_EPS: f64 = 1e-9;

/// The WECC default load factor, used when the record gives none (CompLF = 0).
pub const DEFAULT_LOAD_FACTOR: f64 = 0.8;

/// A motor with its derived constants.
#[derive(Debug, Clone)]
pub struct AcMotor {
    /// The record's parameters.
    pub data: AcMotorData,
    /// Load factor in force.
    pub load_factor: f64,
    /// Stall voltage and break voltage after the load-factor adjustment, pu.
    pub vstall: f64,
    /// Break voltage after the load-factor adjustment, pu.
    pub vbrk: f64,
    /// Where the lower run branch meets the stall curve, pu.
    pub vstallbrk: f64,
    /// Run-curve offsets.
    pub p0: f64,
    /// Run-curve offsets.
    pub q0: f64,
    /// Stall admittance `Gstall + j Bstall`, motor base.
    pub y_stall: C64,
}

/// The discrete and slow states of a motor.
#[derive(Debug, Clone, PartialEq)]
pub struct AcMotorState {
    /// Filtered voltage (`Tv`), pu.
    pub vm: f64,
    /// Time the terminal voltage has been below `Vstall`, s.
    pub stall_timer: f64,
    /// Time the voltage has been above `Vrst` while B is stalled, s.
    pub restart_timer: f64,
    /// Whether part A / part B is stalled.
    pub stalled: [bool; 2],
    /// Thermal states of parts A and B.
    pub theta: [f64; 2],
    /// Untripped fractions of parts A and B (thermal protection, latched).
    pub fth: [f64; 2],
    /// Connected fraction (contactor).
    pub kcon: f64,
    /// Fraction left by the under-voltage relay.
    pub kuv: f64,
    /// Under-voltage relay timers (stages 1 and 2), s.
    pub uv_timer: [f64; 2],
    /// External remaining-load factor (load shedding), 1 = nothing shed.
    pub fon: f64,
}

#[inline]
fn pow(base: f64, exp: f64) -> f64 {
    if base <= 0.0 {
        0.0
    } else if exp == 1.0 {
        base
    } else if exp == 2.0 {
        // The usual Nq1; `powf` costs ten times more and runs in every network iteration.
        base * base
    } else {
        base.powf(exp)
    }
}

/// The factors `1 - exp(-dt / T)` of the two lags of [`AcMotor::update`] (voltage filter
/// `Tv`, thermal `Tth`) for one step length, computed once per step length instead of on
/// every step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LagFactors {
    /// Step, s.
    pub dt: f64,
    /// Voltage filter factor.
    pub voltage: f64,
    /// Thermal factor.
    pub thermal: f64,
}

/// The factor of a first-order lag with time constant `t` over a step `dt` with the input
/// held: exact for a constant input, stable for any step; 1 (no lag) for `t <= 0`.
#[inline]
fn lag_factor(t: f64, dt: f64) -> f64 {
    if t <= 0.0 {
        1.0
    } else {
        1.0 - (-dt / t).exp()
    }
}

impl AcMotor {
    /// Derives the curve constants for an initial terminal voltage `v0`.
    ///
    /// # Errors
    /// Parameters that give no usable curve.
    pub fn new(data: &AcMotorData, v0: f64) -> Result<AcMotor, String> {
        let d = data;
        // Times, voltages and the stall impedance are meaningless below zero (a negative Tstall
        // or Vstall ran, and changed the results, without a word).
        for (name, value) in [
            ("Tstall", d.tstall),
            ("Trst", d.trst),
            ("Tv", d.tv),
            ("Tf", d.tf),
            ("Tth", d.tth),
            ("Ttr1", d.ttr1),
            ("Ttr2", d.ttr2),
            ("Vstall", d.vstall),
            ("Vbrk", d.vbrk),
            ("Vrst", d.vrst),
            ("Vc1off", d.vc1off),
            ("Vc2off", d.vc2off),
            ("Vc1on", d.vc1on),
            ("Vc2on", d.vc2on),
            ("UVtr1", d.uvtr1),
            ("UVtr2", d.uvtr2),
            ("Rstall", d.rstall),
            ("Xstall", d.xstall),
        ] {
            if !(value >= 0.0 && value.is_finite()) {
                return Err(format!(
                    "{name} must be finite and not negative, got {value}"
                ));
            }
        }
        for (name, value) in [("Frst", d.frst), ("Fuvr", d.fuvr)] {
            if !(0.0..=1.0).contains(&value) {
                return Err(format!("{name} is a fraction in [0, 1], got {value}"));
            }
        }
        if !(d.rstall > 0.0 || d.xstall > 0.0) {
            return Err("Rstall and Xstall must not both be zero".into());
        }
        if !(d.comp_pf > 0.0 && d.comp_pf <= 1.0) {
            return Err(format!("CompPF must be in (0, 1], got {}", d.comp_pf));
        }
        if !(v0 > 0.0) {
            return Err(format!("initial voltage must be positive, got {v0}"));
        }
        let lf = if d.comp_lf > 0.0 {
            d.comp_lf
        } else {
            DEFAULT_LOAD_FACTOR
        };
        let adj = 1.0 + d.lfadj * (lf - 1.0);
        let vstall = d.vstall * adj;
        let vbrk = d.vbrk * adj;
        let p_init = lf;
        let q_init = p_init * d.comp_pf.acos().tan();
        // The run curve passes through the initial demand on whichever branch V0 lies (a
        // load bus behind a long feeder can start below Vbrk).
        let (p0, q0) = if v0 >= vbrk {
            (
                p_init - d.kp1 * pow(v0 - vbrk, d.np1),
                q_init - d.kq1 * pow(v0 - vbrk, d.nq1),
            )
        } else {
            (
                p_init - d.kp2 * pow(vbrk - v0, d.np2),
                q_init - d.kq2 * pow(vbrk - v0, d.nq2),
            )
        };
        let y_stall = C64::new(1.0, 0.0) / C64::new(d.rstall, d.xstall);
        let mut vstallbrk = vstall;
        let mut v = 0.4;
        while v < vbrk {
            if p0 + d.kp2 * pow(vbrk - v, d.np2) < y_stall.re * v * v {
                vstallbrk = v;
                break;
            }
            v += 0.001;
        }
        let vstallbrk = vstallbrk.min(vstall);
        if v0 <= vstallbrk.max(vstall) {
            return Err(format!(
                "the initial voltage {v0:.4} pu is at or below the stall voltage {:.4} pu",
                vstallbrk.max(vstall)
            ));
        }
        Ok(AcMotor {
            data: d.clone(),
            load_factor: lf,
            vstall,
            vbrk,
            vstallbrk,
            p0,
            q0,
            y_stall,
        })
    }

    /// The motor base for `p_mw` of A/C load, MVA.
    pub fn mva_base(&self, p_mw: f64) -> f64 {
        p_mw / self.load_factor
    }

    /// Stall admittance, motor base (what the network matrix holds for the whole motor).
    pub fn stall_admittance(&self) -> C64 {
        self.y_stall
    }

    /// The state at the initial voltage `v0`: running, filters settled, thermal at its running
    /// value.
    pub fn initial_state(&self, v0: f64) -> AcMotorState {
        let s = self.run_power(v0, 0.0);
        let i = s.norm() / v0;
        let theta = i * i * self.data.rstall;
        AcMotorState {
            vm: v0,
            stall_timer: 0.0,
            restart_timer: 0.0,
            stalled: [false; 2],
            theta: [theta; 2],
            fth: [1.0; 2],
            kcon: 1.0,
            kuv: 1.0,
            uv_timer: [0.0; 2],
            fon: 1.0,
        }
    }

    /// `P + jQ` of a running part at voltage `v`, frequency deviation `df` (motor base).
    pub fn run_power(&self, v: f64, df: f64) -> C64 {
        let d = &self.data;
        if v <= self.vstallbrk {
            return self.stall_power(v);
        }
        let (p, q) = if v >= self.vbrk {
            let dv = v - self.vbrk;
            (
                self.p0 + d.kp1 * pow(dv, d.np1),
                self.q0 + d.kq1 * pow(dv, d.nq1),
            )
        } else {
            let dv = self.vbrk - v;
            (
                self.p0 + d.kp2 * pow(dv, d.np2),
                self.q0 + d.kq2 * pow(dv, d.nq2),
            )
        };
        C64::new(p * (1.0 + d.cmp_kpf * df), q * (1.0 + d.cmp_kqf * df))
    }

    /// `P + jQ` of a stalled part at voltage `v` (motor base).
    pub fn stall_power(&self, v: f64) -> C64 {
        C64::new(self.y_stall.re, -self.y_stall.im) * (v * v)
    }

    /// Total `P + jQ` drawn (motor base) in state `st` at voltage `v`.
    pub fn power(&self, st: &AcMotorState, v: f64, df: f64) -> C64 {
        let frst = self.data.frst;
        let (a, b) = (st.stalled[0], st.stalled[1]);
        let (fa, fb) = ((1.0 - frst) * st.fth[0], frst * st.fth[1]);
        let total = if a == b {
            // Both parts on the same curve (the usual case): evaluate it once.
            let p = if a {
                self.stall_power(v)
            } else {
                self.run_power(v, df)
            };
            p * (fa + fb)
        } else {
            let part = |stalled: bool| {
                if stalled {
                    self.stall_power(v)
                } else {
                    self.run_power(v, df)
                }
            };
            part(a) * fa + part(b) * fb
        };
        total * (st.kuv * st.kcon * st.fon)
    }

    /// The lag factors for steps of `dt` seconds.
    pub fn lag_factors(&self, dt: f64) -> LagFactors {
        LagFactors {
            dt,
            voltage: lag_factor(self.data.tv, dt),
            thermal: lag_factor(self.data.tth, dt),
        }
    }

    /// Advances the discrete logic and the slow states over an accepted step of `dt` seconds
    /// that ended at terminal voltage `v`.
    pub fn update(&self, st: &mut AcMotorState, v: f64, dt: f64, df: f64) {
        self.update_with(st, v, &self.lag_factors(dt), df);
    }

    /// As [`AcMotor::update`], with the lag factors of the step precomputed.
    pub fn update_with(&self, st: &mut AcMotorState, v: f64, lags: &LagFactors, df: f64) {
        let d = &self.data;
        let dt = lags.dt;
        st.vm += lags.voltage * (v - st.vm);
        // Stall of both parts.
        if v < self.vstall {
            st.stall_timer += dt;
            if st.stall_timer >= d.tstall - TIMER_EPS {
                st.stalled = [true, true];
            }
        } else {
            st.stall_timer = 0.0;
        }
        // Restart of part B.
        if st.stalled[1] && d.frst > 0.0 {
            if v > d.vrst {
                st.restart_timer += dt;
                if st.restart_timer >= d.trst - TIMER_EPS {
                    st.stalled[1] = false;
                    st.restart_timer = 0.0;
                }
            } else {
                st.restart_timer = 0.0;
            }
        }
        // Thermal protection, on the squared current (no square roots on this per-step path).
        let running_i2 = if st.stalled[0] && st.stalled[1] {
            0.0
        } else {
            let vv = v.max(1e-6);
            self.run_power(v, df).norm_sqr() / (vv * vv)
        };
        let stalled_i2 = v * v * self.y_stall.norm_sqr();
        for k in 0..2 {
            let i2 = if st.stalled[k] {
                stalled_i2
            } else {
                running_i2
            };
            st.theta[k] += lags.thermal * (i2 * d.rstall - st.theta[k]);
            if st.stalled[k] && d.th2t > d.th1t {
                let f = ((d.th2t - st.theta[k]) / (d.th2t - d.th1t)).clamp(0.0, 1.0);
                st.fth[k] = st.fth[k].min(f);
            }
        }
        // Contactor with hysteresis on the filtered voltage.
        let band = |vm: f64, lo: f64, hi: f64| {
            if hi > lo {
                ((vm - lo) / (hi - lo)).clamp(0.0, 1.0)
            } else if vm >= hi {
                1.0
            } else {
                0.0
            }
        };
        if st.vm < d.vc1off {
            st.kcon = st.kcon.min(band(st.vm, d.vc2off, d.vc1off));
        }
        if st.vm > d.vc2on {
            st.kcon = st.kcon.max(band(st.vm, d.vc2on, d.vc1on));
        }
        // Under-voltage relay (permanent, stages not cumulative).
        if d.fuvr > 0.0 && st.kuv == 1.0 {
            for (k, (level, delay)) in [(d.uvtr1, d.ttr1), (d.uvtr2, d.ttr2)]
                .into_iter()
                .enumerate()
            {
                if st.vm < level {
                    st.uv_timer[k] += dt;
                    if st.uv_timer[k] >= delay - TIMER_EPS {
                        st.kuv = 1.0 - d.fuvr;
                    }
                } else {
                    st.uv_timer[k] = 0.0;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The WECC/GridPACK defaults of the reference notes (section 1.9).
    fn defaults() -> AcMotorData {
        AcMotorData {
            tstall: 0.033,
            trst: 0.4,
            tv: 0.02,
            tf: 0.05,
            comp_lf: 0.8,
            comp_pf: 0.97,
            vstall: 0.6,
            rstall: 0.124,
            xstall: 0.114,
            lfadj: 0.0,
            kp1: 0.0,
            np1: 1.0,
            kq1: 6.0,
            nq1: 2.0,
            kp2: 12.0,
            np2: 3.2,
            kq2: 11.0,
            nq2: 2.5,
            vbrk: 0.86,
            frst: 0.2,
            vrst: 0.9,
            cmp_kpf: 1.0,
            cmp_kqf: -3.3,
            vc1off: 0.45,
            vc2off: 0.35,
            vc1on: 0.5,
            vc2on: 0.4,
            tth: 10.0,
            th1t: 1.3,
            th2t: 4.3,
            fuvr: 0.0,
            uvtr1: 0.8,
            ttr1: 0.2,
            uvtr2: 0.9,
            ttr2: 5.0,
        }
    }

    /// Negative times, voltages or stall impedances and fractions outside [0, 1] are refused
    /// by name.
    #[test]
    fn parameters_out_of_their_range_are_refused_by_name() {
        type Spoil = fn(&mut AcMotorData);
        let cases: [(&str, Spoil); 6] = [
            ("Tstall", |d| d.tstall = -0.1),
            ("Tv", |d| d.tv = f64::NAN),
            ("Vstall", |d| d.vstall = -0.5),
            ("Xstall", |d| d.xstall = -0.1),
            ("Frst", |d| d.frst = 5.0),
            ("Fuvr", |d| d.fuvr = -0.1),
        ];
        for (name, spoil) in cases {
            let mut d = defaults();
            spoil(&mut d);
            let err = AcMotor::new(&d, 1.0).err().unwrap();
            assert!(err.starts_with(name), "{name}: {err}");
        }
    }

    #[test]
    fn run_and_stall_curves_match_the_tabulated_values() {
        let m = AcMotor::new(&defaults(), 1.0).unwrap();
        assert!((m.vstallbrk - 0.520).abs() < 1.5e-3, "{}", m.vstallbrk);
        // Reference notes, section 1.9 (motor base, f = 1 pu).
        for (v, p, q) in [
            (1.10, 0.800, 0.428),
            (1.00, 0.800, 0.200),
            (0.90, 0.800, 0.092),
            (0.86, 0.800, 0.083),
            (0.80, 0.801, 0.093),
            (0.70, 0.834, 0.196),
            (0.60, 0.961, 0.462),
            (0.55, 1.083, 0.671),
        ] {
            let s = m.run_power(v, 0.0);
            assert!(
                (s.re - p).abs() < 1e-3 && (s.im - q).abs() < 1e-3,
                "V = {v}: {s}"
            );
        }
        for (v, p, q) in [
            (1.0, 4.371, 4.018),
            (0.7, 2.142, 1.969),
            (0.5, 1.093, 1.005),
        ] {
            let s = m.stall_power(v);
            assert!(
                (s.re - p).abs() < 1e-3 && (s.im - q).abs() < 1e-3,
                "V = {v}: {s}"
            );
        }
        // Below Vstallbrk a running motor follows the stall curve.
        assert_eq!(m.run_power(0.5, 0.0), m.stall_power(0.5));
        // Frequency: +1 % raises P by CmpKpf % and lowers Q by 3.3 %.
        let s = m.run_power(1.0, 0.01);
        assert!((s.re - 0.808).abs() < 1e-9 && (s.im - 0.2 * (1.0 - 0.033) - 0.0).abs() < 1e-3);
    }

    #[test]
    fn starts_on_the_lower_branch_below_vbrk() {
        // V0 = 0.80 < Vbrk = 0.86: P0 = 0.8 - 12 * 0.06^3.2, by hand
        // 0.06^3.2 = exp(3.2 ln 0.06) = exp(-9.00291) = 1.23051e-4, times 12 = 1.47661e-3,
        // so P0 = 0.798523.
        let m = AcMotor::new(&defaults(), 0.80).unwrap();
        assert!((m.p0 - 0.798523).abs() < 1e-6, "{}", m.p0);
        let s = m.run_power(0.80, 0.0);
        assert!((s.re - 0.8).abs() < 1e-12, "{s}");
        assert!((s.im - 0.8 * 0.97f64.acos().tan()).abs() < 1e-12, "{s}");
        // Starting stalled is refused.
        assert!(AcMotor::new(&defaults(), 0.55).is_err());
    }

    #[test]
    fn stalls_after_tstall_and_part_b_restarts() {
        let m = AcMotor::new(&defaults(), 1.0).unwrap();
        let dt = 1.0 / 240.0;
        let mut st = m.initial_state(1.0);
        // 7 steps (29 ms) below Vstall: not yet (Tstall = 33 ms).
        for _ in 0..7 {
            m.update(&mut st, 0.5, dt, 0.0);
        }
        assert_eq!(st.stalled, [false, false]);
        m.update(&mut st, 0.5, dt, 0.0);
        assert_eq!(st.stalled, [true, true]);
        // Voltage back above Vrst = 0.9: B restarts after Trst = 0.4 s (96 steps), A never.
        for _ in 0..95 {
            m.update(&mut st, 0.95, dt, 0.0);
        }
        assert_eq!(st.stalled, [true, true]);
        m.update(&mut st, 0.95, dt, 0.0);
        assert_eq!(st.stalled, [true, false]);
        // A stalled motor draws the stall power on its A share.
        let s = m.power(&st, 0.95, 0.0);
        let want = m.stall_power(0.95) * 0.8 * st.fth[0] + m.run_power(0.95, 0.0) * 0.2;
        assert!((s - want).norm() < 1e-12);
    }

    #[test]
    fn thermal_protection_trips_a_stalled_motor_gradually() {
        // Reference notes, section 1.7: stalled at 0.9 pu, theta reaches Th1t = 1.3 after about
        // 4.3 s and the untripped fraction is about 0.68 at 10 s.
        let m = AcMotor::new(&defaults(), 1.0).unwrap();
        let dt = 1.0 / 240.0;
        let mut st = m.initial_state(1.0);
        assert!((st.theta[0] - 0.0843).abs() < 1e-3, "{}", st.theta[0]);
        st.stalled = [true, true];
        let mut t_trip = None;
        for k in 1..=2400 {
            m.update(&mut st, 0.899, dt, 0.0);
            st.stalled[1] = true; // hold B stalled too (0.899 < Vrst)
            if t_trip.is_none() && st.fth[0] < 1.0 {
                t_trip = Some(k as f64 * dt);
            }
        }
        let t = t_trip.unwrap();
        assert!((t - 4.3).abs() < 0.15, "thermal trip starts at {t}");
        assert!((st.fth[0] - 0.68).abs() < 0.03, "{}", st.fth[0]);
    }

    #[test]
    fn contactor_hysteresis_and_uv_relay() {
        let mut d = defaults();
        d.fuvr = 0.1;
        d.uvtr1 = 0.6;
        d.ttr1 = 0.02;
        let m = AcMotor::new(&d, 1.0).unwrap();
        let dt = 1.0 / 240.0;
        let mut st = m.initial_state(1.0);
        // Hold 0.38 pu long enough for the filter to settle: connected (0.38-0.35)/0.1 = 0.3.
        for _ in 0..100 {
            m.update(&mut st, 0.38, dt, 0.0);
        }
        assert!((st.kcon - 0.3).abs() < 1e-6, "{}", st.kcon);
        assert!((st.kuv - 0.9).abs() < 1e-12, "UV relay trips Fuvr");
        // Back to 0.43: inside both bands, the fraction stays where the dip left it.
        for _ in 0..100 {
            m.update(&mut st, 0.43, dt, 0.0);
        }
        assert!((st.kcon - 0.3).abs() < 1e-6, "{}", st.kcon);
        // 0.46: reconnects to (0.46 - 0.40)/0.1 = 0.6; 0.55: all of it.
        for _ in 0..100 {
            m.update(&mut st, 0.46, dt, 0.0);
        }
        assert!((st.kcon - 0.6).abs() < 1e-6, "{}", st.kcon);
        for _ in 0..100 {
            m.update(&mut st, 0.55, dt, 0.0);
        }
        assert_eq!(st.kcon, 1.0);
        assert!((st.kuv - 0.9).abs() < 1e-12, "the UV trip is permanent");
    }
}
