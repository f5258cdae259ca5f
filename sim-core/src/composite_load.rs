//! The composite load (CMLDBLU2, the WECC CMPLDW structure) as the reference environment
//! builds it: each record moves one load of a high-voltage bus behind a substation
//! transformer and a feeder onto a new load bus, where a single-phase A/C motor (motor D)
//! takes a fraction of it and a static part the rest.
//!
//! ```text
//!  HV bus ──Xxf── <bus>_lowBus ──Rfdr + jXfdr── <bus>_loadBus ── motor D  (FmD of P)
//!                      │ Bss                                   └─ static   (the rest)
//! ```
//!
//! Impedances are on the load's MVA base (`MVA > 0` in the record: that many MVA; `MVA < 0`:
//! `P / |MVA|`, so the shipped `-1.25` gives `0.8 P`; `MVA = 0`: `P / 0.8`). The
//! initialization is the reference simulator's (InterPSS `DynLoadCMPLDWImpl`):
//! 1. with the high-voltage bus at its solved voltage and drawing the original `P + jQ`, the
//!    substation transformer's tap (on its low side, with the fixed taps `TfixHS`, `TfixLS`)
//!    is set so that the low-side voltage is the middle of `[Vmin, Vmax]`, limited to
//!    `[Tmin, Tmax]` and rounded to whole `step`s (inside the limits). This happens whatever the
//!    `LTC` flag says; the tap then stays fixed (no LTC action is simulated: every shipped
//!    record has `LTC = 0`);
//! 2. a forward sweep gives the low-side and load-bus voltages; if the load bus would be below
//!    0.95 pu, the feeder impedance is reduced in 1 % steps until it is not;
//! 3. the load bus is given exactly the power that arrives there. The motor takes `FmD` of its
//!    active power at its own power factor `CompPF`; the static part takes the remaining `P` and
//!    whatever `Q` is left (constant impedance in the dynamics: the reference's "remaining loads
//!    as constant impedance", which also absorbs the WECC model's load-end compensation).
//!
//! A power flow of the expanded case therefore reproduces the base solution at every original
//! bus, which the tests check.
//!
//! The three-phase motors A, B and C and the electronic load of the record are parsed and kept
//! ([`crate::case::dyr::Cmld`]) but not simulated, as in the reference environment; their
//! shares are part of the static load.
//!
//! New buses are numbered `LOW_BUS_BASE + bus` and `LOAD_BUS_BASE + bus`, named
//! `<bus>_lowBus` and `<bus>_loadBus`, in the high-voltage bus's area and zone, with a
//! 12.47 kV base (a distribution feeder; below any transmission observation threshold).

use num_complex::Complex64 as C64;
use serde::Serialize;

use crate::case::dyr::{AcMotor as AcMotorData, DynModel, DynamicData};
use crate::case::{
    Branch, Bus, BusKind, Case, FixedShunt, ImpedanceCode, Load, MagnetizingCode, PairImpedance,
    ShuntOrigin, Transformer, Winding, WindingCode,
};
use crate::dynamics::MotorSpec;
use crate::network::Network;
use crate::powerflow::PowerFlowSolution;

/// Number added to a bus number for its composite load's low-side bus.
pub const LOW_BUS_BASE: u32 = 1_000_000;
/// Number added to a bus number for its composite load's load bus.
pub const LOAD_BUS_BASE: u32 = 2_000_000;
/// Base voltage of the new buses, kV.
pub const FEEDER_KV: f64 = 12.47;
/// Load identifiers of the two parts at a load bus.
pub const MOTOR_LOAD_ID: &str = "MD";
/// Load identifier of the static part.
pub const STATIC_LOAD_ID: &str = "ST";

/// The reference keeps every load bus at or above this voltage at initialization, pu.
const MIN_LOAD_BUS_PU: f64 = 0.95;

/// The substation transformer tap that gives the low side `v_low` when the high side is at
/// `vt` and draws `s` through the reactance `x` (system pu): from
/// `|V_low| = tap |Vt - jX conj(S / Vt)|`. Limited to `[tmin, tmax]`; inside the limits,
/// rounded to whole steps from 1.
fn initial_tap(vt: f64, s: C64, x: f64, v_low: f64, (tmin, tmax): (f64, f64), step: f64) -> f64 {
    let behind = ((s.im * x - vt * vt).powi(2) + (x * s.re).powi(2)).sqrt();
    let tap = vt * v_low / behind;
    if tap < tmin {
        tmin
    } else if tap > tmax {
        tmax
    } else if step > 0.0 {
        1.0 + ((tap - 1.0) / step).round() * step
    } else {
        tap
    }
}

/// Overrides of the record's motor-D data (the environment configs `paper` and `rlgc`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CompositeOptions {
    /// Motor fraction of the load-bus active power (the record's `FmD` if none).
    pub motor_fraction: Option<f64>,
    /// Stall voltage, pu (`Vstall`).
    pub vstall_pu: Option<f64>,
    /// Stall delay, s (`Tstall`).
    pub tstall_s: Option<f64>,
    /// Motor load factor (`CompLF`; the motor base is `P / CompLF`).
    pub load_factor: Option<f64>,
}

/// One composite load after the expansion.
#[derive(Debug, Clone, Serialize)]
pub struct CompositeLoad {
    /// The high-voltage bus of the record.
    pub bus: u32,
    /// The load identifier of the record.
    pub load_id: String,
    /// The new low-side bus.
    pub low_bus: u32,
    /// The new load bus (the load-shedding target).
    pub load_bus: u32,
    /// Zone of the high-voltage bus.
    pub zone: u32,
    /// Active and reactive power the composite load draws at the high-voltage bus initially.
    pub p_mw: f64,
    /// Reactive power at the high-voltage bus, Mvar.
    pub q_mvar: f64,
    /// Active power arriving at the load bus, MW (`p_mw` less the feeder losses).
    pub load_p_mw: f64,
    /// Reactive power at the load bus, Mvar.
    pub load_q_mvar: f64,
    /// Motor fraction in force.
    pub motor_fraction: f64,
    /// Motor demand, MW and Mvar.
    pub motor_p_mw: f64,
    /// Motor reactive demand, Mvar.
    pub motor_q_mvar: f64,
    /// The MVA base of the feeder and transformer impedances.
    pub mva_base: f64,
    /// The substation transformer's low-side tap set at initialization.
    pub tap: f64,
    /// Factor applied to the feeder impedance to keep the load bus at or above 0.95 pu (1:
    /// none needed).
    pub feeder_scale: f64,
    /// Initial voltage magnitudes of the low-side and load buses, pu.
    pub v_low_pu: f64,
    /// Initial load-bus voltage, pu.
    pub v_load_pu: f64,
    /// Index of the motor's load in the expanded case's loads.
    pub motor_load: usize,
    /// Index of the static part's load.
    pub static_load: usize,
    /// Motor data in force (the record's, with the overrides).
    #[serde(skip)]
    pub motor: AcMotorData,
    /// DYR line of the record.
    pub line: usize,
}

/// A case with its composite loads expanded.
#[derive(Debug, Clone)]
pub struct CompositeCase {
    /// The expanded case (new buses, branches and loads; the stored voltages are the swept
    /// solution, so a power flow starts at its answer).
    pub case: Case,
    /// The composite loads in DYR record order.
    pub loads: Vec<CompositeLoad>,
}

impl CompositeCase {
    /// The motors to hand to [`crate::dynamics::Simulator::with_motors`].
    pub fn motor_specs(&self) -> Vec<MotorSpec> {
        self.loads
            .iter()
            .map(|l| MotorSpec {
                load: l.motor_load,
                data: l.motor.clone(),
            })
            .collect()
    }
}

/// Why a composite load could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}: CMLDBLU2 at bus {bus} '{id}': {message}")]
pub struct CompositeError {
    /// DYR file.
    pub file: String,
    /// Line of the record.
    pub line: usize,
    /// Bus.
    pub bus: u32,
    /// Load identifier.
    pub id: String,
    /// What is wrong.
    pub message: String,
}

/// Expands every CMLDBLU2 record of `dyr` in `case`, whose power flow `pf` (on `net`, built
/// from `case`) gives the high-voltage bus voltages.
///
/// # Errors
/// A record whose bus or load is absent, out of service or draws no power, data that give no
/// feeder, a bus number too large for the numbering scheme, or a second record on one load.
pub fn expand(
    case: &Case,
    net: &Network,
    pf: &PowerFlowSolution,
    dyr: &DynamicData,
    options: &CompositeOptions,
) -> Result<CompositeCase, CompositeError> {
    let mut out = case.clone();
    let mut loads = Vec::new();
    let mut removed = Vec::new();
    let sbase = case.id.sbase_mva;
    let v = pf.voltages();
    for rec in &dyr.records {
        let DynModel::Cmldblu2(cmld) = &rec.model else {
            continue;
        };
        let err = |message: String| CompositeError {
            file: dyr.source.clone(),
            line: rec.line,
            bus: rec.bus,
            id: rec.id.clone(),
            message,
        };
        if rec.bus >= LOW_BUS_BASE {
            return Err(err(format!(
                "bus numbers must be below {LOW_BUS_BASE} to number the new buses"
            )));
        }
        let li = case
            .loads
            .iter()
            .position(|l| l.bus == rec.bus && l.id.trim().eq_ignore_ascii_case(rec.id.trim()))
            .ok_or_else(|| err("no load with this bus and identifier in the case".into()))?;
        if removed.contains(&li) {
            return Err(err("a second composite load for the same load".into()));
        }
        let load = &case.loads[li];
        if !load.in_service {
            return Err(err("the load is out of service".into()));
        }
        let bus = case
            .buses
            .iter()
            .find(|b| b.number == rec.bus)
            .ok_or_else(|| err("the bus is not in the case".into()))?;
        let i_net = net
            .bus_index(rec.bus)
            .ok_or_else(|| err("the bus is not in the network".into()))?;
        let v_hv = v[i_net];
        let vm = v_hv.norm();
        let s_mva = C64::new(
            load.p_mw + load.ip_mw * vm + load.yp_mw * vm * vm,
            load.q_mvar + load.iq_mvar * vm - load.yq_mvar * vm * vm,
        );
        if !(s_mva.re > 0.0) {
            return Err(err(format!(
                "the load must draw active power, got {:.3} MW",
                s_mva.re
            )));
        }
        let head = |name: &str| cmld.head(name).expect("a CMLDBLU2 head name");
        let mva = match head("MVA") {
            m if m > 0.0 => m,
            m if m < 0.0 => s_mva.re / -m,
            _ => return Err(err("MVA must not be zero".into())),
        };
        let z_base = sbase / mva;
        let x_xf = head("Xxf") * z_base;
        let mut z_fdr = C64::new(head("Rfdr"), head("Xfdr")) * z_base;
        let b_ss = head("Bss") * mva / sbase;
        if x_xf <= 0.0 || z_fdr.norm() == 0.0 {
            return Err(err(format!(
                "the transformer reactance and the feeder impedance must be positive (Xxf {}, Rfdr {}, Xfdr {})",
                head("Xxf"),
                head("Rfdr"),
                head("Xfdr")
            )));
        }
        let (t_hs, t_ls) = (head("TfixHS"), head("TfixLS"));
        if !(t_hs > 0.0 && t_ls > 0.0) {
            return Err(err(format!(
                "TfixHS and TfixLS must be positive, got {t_hs} and {t_ls}"
            )));
        }
        // 1. The tap that puts the low side at mid-band (the two-bus power-flow relation).
        let s = s_mva / sbase;
        let tap = initial_tap(
            vm,
            s,
            x_xf * t_hs * t_hs,
            (head("Vmin") + head("Vmax")) / 2.0,
            (head("Tmin"), head("Tmax")),
            head("step"),
        );
        // 2. Forward sweep: bus I -- TfixHS:1 -- jX -- 1:(TfixLS tap) -- low side.
        let (t1, t2) = (t_hs, t_ls * tap);
        let i_xf = (s / v_hv).conj();
        let v_low = t2 * (v_hv / t1 - C64::new(0.0, x_xf) * (i_xf * t1));
        let i_low = i_xf * t1 / t2;
        let i_fdr = i_low - C64::new(0.0, b_ss) * v_low;
        let mut v_load = v_low - z_fdr * i_fdr;
        let mut feeder_scale = 1.0;
        if v_load.norm() < MIN_LOAD_BUS_PU && v_low.norm() >= MIN_LOAD_BUS_PU {
            let mut k = 100;
            while k > 1
                && (v_low - z_fdr * (f64::from(k) / 100.0) * i_fdr).norm() <= MIN_LOAD_BUS_PU
            {
                k -= 1;
            }
            feeder_scale = f64::from(k) / 100.0;
            z_fdr *= feeder_scale;
            v_load = v_low - z_fdr * i_fdr;
        }
        let s_load = v_load * i_fdr.conj() * sbase;
        let mut motor = cmld.motor_d();
        if let Some(x) = options.vstall_pu {
            motor.vstall = x;
        }
        if let Some(x) = options.tstall_s {
            motor.tstall = x;
        }
        if let Some(x) = options.load_factor {
            motor.comp_lf = x;
        }
        let fmd = options.motor_fraction.unwrap_or(head("FmD"));
        if !(0.0..=1.0).contains(&fmd) {
            return Err(err(format!(
                "the motor fraction must be in [0, 1], got {fmd}"
            )));
        }
        if !(motor.comp_pf > 0.0 && motor.comp_pf <= 1.0) {
            return Err(err(format!(
                "CompPF must be in (0, 1], got {}",
                motor.comp_pf
            )));
        }
        let motor_p = fmd * s_load.re;
        let motor_q = motor_p * motor.comp_pf.acos().tan();

        let low_bus = LOW_BUS_BASE + rec.bus;
        let load_bus = LOAD_BUS_BASE + rec.bus;
        for (number, name, vb) in [
            (low_bus, format!("{}_lowBus", rec.bus), v_low),
            (load_bus, format!("{}_loadBus", rec.bus), v_load),
        ] {
            if case.buses.iter().any(|b| b.number == number) {
                return Err(err(format!("bus {number} already exists")));
            }
            out.buses.push(Bus {
                number,
                name,
                base_kv: FEEDER_KV,
                kind: BusKind::Pq,
                area: bus.area,
                zone: bus.zone,
                owner: bus.owner,
                vm_pu: vb.norm(),
                va_deg: vb.arg().to_degrees(),
                line: rec.line,
            });
        }
        let winding = |windv: f64| Winding {
            windv,
            nomv_kv: 0.0,
            angle_deg: 0.0,
            rates_mva: [0.0; 3],
            cod: 0,
            cont: 0,
            limits: [1.1, 0.9, 1.1, 0.9],
            ntp: 33,
            tab: 0,
            comp: (0.0, 0.0),
        };
        out.transformers.push(Transformer {
            buses: [rec.bus, low_bus, 0],
            ckt: "XF".into(),
            cw: WindingCode::RatioOfBusBase,
            cz: ImpedanceCode::SystemBase,
            cm: MagnetizingCode::SystemBase,
            mag1: 0.0,
            mag2: 0.0,
            name: format!("{}_xfmr", rec.bus),
            status: 1,
            impedances: vec![PairImpedance {
                r: 0.0,
                x: x_xf,
                sbase_mva: sbase,
            }],
            star: (1.0, 0.0),
            windings: vec![winding(t1), winding(t2)],
            line: rec.line,
        });
        out.branches.push(Branch {
            from: low_bus,
            to: load_bus,
            ckt: "FD".into(),
            r_pu: z_fdr.re,
            x_pu: z_fdr.im,
            b_pu: 0.0,
            rates_mva: [0.0; 3],
            shunt_from_pu: (0.0, 0.0),
            shunt_to_pu: (0.0, 0.0),
            in_service: true,
            length: 0.0,
            line: rec.line,
        });
        if b_ss != 0.0 {
            out.fixed_shunts.push(FixedShunt {
                bus: low_bus,
                id: "SS".into(),
                in_service: true,
                g_mw: 0.0,
                b_mvar: b_ss * sbase,
                origin: ShuntOrigin::Record,
                line: rec.line,
            });
        }
        let part = |id: &str, p: f64, q: f64| Load {
            bus: load_bus,
            id: id.into(),
            in_service: true,
            area: load.area,
            zone: load.zone,
            p_mw: p,
            q_mvar: q,
            ip_mw: 0.0,
            iq_mvar: 0.0,
            yp_mw: 0.0,
            yq_mvar: 0.0,
            owner: load.owner,
            line: rec.line,
        };
        out.loads.push(part(MOTOR_LOAD_ID, motor_p, motor_q));
        out.loads.push(part(
            STATIC_LOAD_ID,
            s_load.re - motor_p,
            s_load.im - motor_q,
        ));
        removed.push(li);
        loads.push(CompositeLoad {
            bus: rec.bus,
            load_id: rec.id.trim().to_string(),
            low_bus,
            load_bus,
            zone: bus.zone,
            p_mw: s_mva.re,
            q_mvar: s_mva.im,
            load_p_mw: s_load.re,
            load_q_mvar: s_load.im,
            motor_fraction: fmd,
            motor_p_mw: motor_p,
            motor_q_mvar: motor_q,
            mva_base: mva,
            tap,
            feeder_scale,
            v_low_pu: v_low.norm(),
            v_load_pu: v_load.norm(),
            motor_load: 0,
            static_load: 0,
            motor,
            line: rec.line,
        });
    }
    // Remove the moved loads and record where the new ones ended up.
    let mut k = 0;
    out.loads.retain(|_| {
        let keep = !removed.contains(&k);
        k += 1;
        keep
    });
    for l in &mut loads {
        let find = |id: &str| {
            out.loads
                .iter()
                .position(|x| x.bus == l.load_bus && x.id == id)
                .expect("just added")
        };
        l.motor_load = find(MOTOR_LOAD_ID);
        l.static_load = find(STATIC_LOAD_ID);
    }
    // Every other bus starts from the solved voltages too.
    for b in &mut out.buses {
        if let Some(i) = net.bus_index(b.number) {
            b.vm_pu = v[i].norm();
            b.va_deg = v[i].arg().to_degrees();
        }
    }
    Ok(CompositeCase { case: out, loads })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tap_by_hand() {
        // Vt = 1, S = 0.8 + j0.2, X = 0.1: |Vt - jX conj(S)/Vt| = |1 - j0.1 (0.8 - j0.2)|
        // = |0.98 - j0.08| = 0.983260; for 1.0325 pu the tap is 1.0325 / 0.983260 = 1.050079,
        // 8 steps of 0.00625 above 1: 1.05.
        let t = initial_tap(1.0, C64::new(0.8, 0.2), 0.1, 1.0325, (0.9, 1.1), 0.00625);
        assert!((t - 1.05).abs() < 1e-12, "{t}");
        let raw = initial_tap(1.0, C64::new(0.8, 0.2), 0.1, 1.0325, (0.9, 1.1), 0.0);
        assert!((raw - 1.050079).abs() < 1e-6, "{raw}");
        // Clipped at Tmax.
        assert_eq!(
            initial_tap(0.8, C64::new(0.8, 0.2), 0.1, 1.0325, (0.9, 1.1), 0.00625),
            1.1
        );
    }
}
