//! The per-unit network model built from a [`Case`]: buses, branch admittances, shunts, loads
//! and generators on the system MVA base, with out-of-service elements dropped and islands found.
//!
//! Conventions (also in `docs/simulator-design.md`, "Network conventions"):
//! - Every branch is a two-port with admittances `y_ff, y_ft, y_tf, y_tt` so that
//!   `I_from = y_ff V_from + y_ft V_to` and `I_to = y_tf V_from + y_tt V_to` (pu, system base).
//! - A two-winding transformer is `bus I -- t1:1 -- Z -- 1:t2 -- bus J`, with the complex ratio
//!   `t1 = |t1| e^{j ANG1}` on winding 1 (the bus-I side) and the real ratio `t2` on winding 2,
//!   both in pu of the bus base voltages. This is PSS/E's model; with `t2 = 1` it is MATPOWER's.
//! - The magnetizing admittance (`MAG1`, `MAG2`) is split half at each winding behind its ratio by
//!   default ([`MagnetizingPlacement::SplitHalf`], what ANDES does and what the stored solution of
//!   the 300-bus file was computed with), or put at bus I ([`MagnetizingPlacement::AtBusI`]).
//! - A three-winding transformer becomes a star bus and three such two-ports, one per winding.

pub mod ybus;

use std::collections::HashMap;

use num_complex::Complex64 as C64;
use serde::Serialize;

use crate::case::{BusKind, Case, ImpedanceCode, MagnetizingCode, Transformer, WindingCode};

pub use ybus::YBus;

/// Where a transformer's magnetizing admittance goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MagnetizingPlacement {
    /// Half behind each winding's ratio (ANDES / MATPOWER line-charging convention).
    #[default]
    SplitHalf,
    /// All of it at bus I, outside the ratio (PSS/E's documented placement).
    AtBusI,
}

/// Options for building a network.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetworkOptions {
    /// Magnetizing admittance placement.
    pub magnetizing: MagnetizingPlacement,
    /// Non-transformer branches with `R = 0` and `|X|` at or below this (pu) are PSS/E
    /// zero-impedance lines; they are modelled with `X` equal to the threshold (PSS/E `THRSHZ`,
    /// default 1e-4) and reported.
    pub zero_impedance_threshold: f64,
}

impl Default for NetworkOptions {
    fn default() -> Self {
        NetworkOptions {
            magnetizing: MagnetizingPlacement::SplitHalf,
            zero_impedance_threshold: 1e-4,
        }
    }
}

/// Where a network bus comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum BusOrigin {
    /// A bus record (its line).
    Case {
        /// Source line.
        line: usize,
    },
    /// The star point of a three-winding transformer (the transformer's index in the case).
    Star {
        /// Index into `Case::transformers`.
        transformer: usize,
    },
}

/// A network bus.
#[derive(Debug, Clone, Serialize)]
pub struct NetBus {
    /// Bus number (star points get numbers above the largest case bus).
    pub number: u32,
    /// Name.
    pub name: String,
    /// Base voltage, kV.
    pub base_kv: f64,
    /// Area.
    pub area: u32,
    /// Zone.
    pub zone: u32,
    /// Bus type from the case (star points are PQ).
    pub kind: BusKind,
    /// Stored voltage magnitude, pu.
    pub vm_pu: f64,
    /// Stored voltage angle, radians.
    pub va_rad: f64,
    /// Origin.
    pub origin: BusOrigin,
    /// Index of the island this bus belongs to.
    pub island: usize,
}

/// What a branch represents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum BranchKind {
    /// A non-transformer branch (index into `Case::branches`).
    Line(usize),
    /// A two-winding transformer (index into `Case::transformers`).
    Transformer(usize),
    /// One winding of a three-winding transformer, from the winding bus to the star bus.
    TransformerWinding(usize, u8),
}

/// A branch as a two-port admittance.
#[derive(Debug, Clone, Serialize)]
pub struct NetBranch {
    /// From bus index.
    pub from: usize,
    /// To bus index.
    pub to: usize,
    /// `[y_ff, y_ft, y_tf, y_tt]`, pu on the system base.
    #[serde(skip)]
    pub y: [C64; 4],
    /// What it is.
    pub kind: BranchKind,
    /// Circuit identifier.
    pub ckt: String,
}

/// A load on the system base. Consumption convention.
#[derive(Debug, Clone, Serialize)]
pub struct NetLoad {
    /// Bus index.
    pub bus: usize,
    /// Index into `Case::loads`.
    pub case_index: usize,
    /// Constant power, pu.
    #[serde(skip)]
    pub s_pu: C64,
    /// Constant current at 1 pu voltage, pu (`P + jQ` drawn at |V| = 1, scales with |V|).
    #[serde(skip)]
    pub i_pu: C64,
    /// Constant admittance at 1 pu voltage, pu (`P + jQ` drawn at |V| = 1, scales with |V|^2).
    #[serde(skip)]
    pub y_pu: C64,
}

/// An in-service generator on the system base.
#[derive(Debug, Clone, Serialize)]
pub struct NetGen {
    /// Bus index.
    pub bus: usize,
    /// Index into `Case::generators`.
    pub case_index: usize,
    /// Machine identifier.
    pub id: String,
    /// Source impedance `ZR + j ZX`, pu on the machine base (used by the dynamic models).
    pub zsource_pu: (f64, f64),
    /// Scheduled active power, pu.
    pub p_pu: f64,
    /// Scheduled reactive power, pu (used when the bus is not voltage controlled).
    pub q_pu: f64,
    /// Reactive limits, pu.
    pub qmax_pu: f64,
    /// Reactive limits, pu.
    pub qmin_pu: f64,
    /// Voltage setpoint, pu.
    pub vs_pu: f64,
    /// Machine base, MVA.
    pub mbase_mva: f64,
}

/// A connected part of the network.
#[derive(Debug, Clone, Serialize)]
pub struct Island {
    /// Bus indices.
    pub buses: Vec<usize>,
    /// Swing buses in it.
    pub swing_buses: Vec<usize>,
    /// Whether it is solved (an island with neither swing bus, load nor generation is dead and is
    /// left out with a warning).
    pub energized: bool,
}

/// Network construction problems that make the case unsolvable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum NetworkError {
    /// An island carries load or generation but has no swing bus.
    #[error("island of {n_buses} buses (including bus {example}) has load or generation but no swing bus")]
    IslandWithoutSwing {
        /// Size.
        n_buses: usize,
        /// A bus in it.
        example: u32,
    },
    /// A swing bus without an in-service generator: nothing could supply its power (PSS/E
    /// refuses such a case too).
    #[error("swing bus {bus} has no in-service generator")]
    SwingWithoutGenerator {
        /// The bus.
        bus: u32,
    },
    /// A transformer's data cannot be converted.
    #[error("{file}:{line}: transformer {from}-{to} ckt {ckt}: {message}")]
    Transformer {
        /// File.
        file: String,
        /// Line.
        line: usize,
        /// Bus I.
        from: u32,
        /// Bus J.
        to: u32,
        /// Circuit.
        ckt: String,
        /// Problem.
        message: String,
    },
    /// A branch has zero series impedance.
    #[error("{file}:{line}: branch {from}-{to} ckt {ckt}: zero series impedance")]
    ZeroImpedance {
        /// File.
        file: String,
        /// Line.
        line: usize,
        /// From bus.
        from: u32,
        /// To bus.
        to: u32,
        /// Circuit.
        ckt: String,
    },
}

/// The network model.
#[derive(Debug, Clone, Serialize)]
pub struct Network {
    /// System base, MVA.
    pub sbase_mva: f64,
    /// Base frequency, Hz.
    pub base_frequency_hz: f64,
    /// Buses (in case order, then star points).
    pub buses: Vec<NetBus>,
    /// Branches.
    pub branches: Vec<NetBranch>,
    /// Fixed shunt admittance per bus (fixed shunts and switched shunts at `BINIT`), pu.
    #[serde(skip)]
    pub bus_shunt_pu: Vec<C64>,
    /// Loads.
    pub loads: Vec<NetLoad>,
    /// In-service generators at energized buses.
    pub gens: Vec<NetGen>,
    /// Islands.
    pub islands: Vec<Island>,
    /// Warnings raised while building.
    pub warnings: Vec<String>,
    #[serde(skip)]
    index: HashMap<u32, usize>,
}

impl Network {
    /// Builds the network from a case.
    ///
    /// # Errors
    /// [`NetworkError`] when the data cannot form a solvable network.
    pub fn from_case(case: &Case, options: &NetworkOptions) -> Result<Network, NetworkError> {
        Builder {
            case,
            options,
            warnings: Vec::new(),
        }
        .build()
    }

    /// Index of bus `number`, if it is in the network.
    pub fn bus_index(&self, number: u32) -> Option<usize> {
        self.index.get(&number).copied()
    }

    /// Number of buses.
    pub fn n_buses(&self) -> usize {
        self.buses.len()
    }

    /// Whether bus `idx` belongs to an energized island.
    pub fn is_energized(&self, idx: usize) -> bool {
        self.islands[self.buses[idx].island].energized
    }
}

struct Builder<'a> {
    case: &'a Case,
    options: &'a NetworkOptions,
    warnings: Vec<String>,
}

impl Builder<'_> {
    fn build(mut self) -> Result<Network, NetworkError> {
        let case = self.case;
        let sbase = case.id.sbase_mva;
        let mut buses = Vec::with_capacity(case.buses.len());
        let mut index = HashMap::with_capacity(case.buses.len());
        for b in &case.buses {
            if b.kind == BusKind::Isolated {
                continue;
            }
            index.insert(b.number, buses.len());
            buses.push(NetBus {
                number: b.number,
                name: b.name.clone(),
                base_kv: b.base_kv,
                area: b.area,
                zone: b.zone,
                kind: b.kind,
                vm_pu: b.vm_pu,
                va_rad: b.va_deg.to_radians(),
                origin: BusOrigin::Case { line: b.line },
                island: 0,
            });
        }
        let n_isolated = case.buses.len() - buses.len();
        if n_isolated > 0 {
            self.warnings.push(format!(
                "{n_isolated} isolated bus(es) (IDE=4) left out of the network"
            ));
        }
        let mut next_star = case.buses.iter().map(|b| b.number).max().unwrap_or(0) + 1;

        let mut branches = Vec::with_capacity(case.branches.len() + case.transformers.len());
        let mut dropped = 0usize;
        for (k, br) in case.branches.iter().enumerate() {
            if !br.in_service {
                continue;
            }
            let (Some(&f), Some(&t)) = (index.get(&br.from), index.get(&br.to)) else {
                dropped += 1;
                continue;
            };
            let mut x = br.x_pu;
            if br.r_pu == 0.0 && x.abs() <= self.options.zero_impedance_threshold {
                if self.options.zero_impedance_threshold == 0.0 {
                    return Err(NetworkError::ZeroImpedance {
                        file: case.source.clone(),
                        line: br.line,
                        from: br.from,
                        to: br.to,
                        ckt: br.ckt.clone(),
                    });
                }
                self.warnings.push(format!(
                    "{}:{}: branch {}-{} ckt {} is a zero-impedance line (X = {}); modelled with X = {}",
                    case.source, br.line, br.from, br.to, br.ckt, br.x_pu, self.options.zero_impedance_threshold
                ));
                x = if x < 0.0 {
                    -self.options.zero_impedance_threshold
                } else {
                    self.options.zero_impedance_threshold
                };
            }
            let ys = C64::new(1.0, 0.0) / C64::new(br.r_pu, x);
            let half_b = C64::new(0.0, br.b_pu / 2.0);
            let yi = C64::new(br.shunt_from_pu.0, br.shunt_from_pu.1);
            let yj = C64::new(br.shunt_to_pu.0, br.shunt_to_pu.1);
            branches.push(NetBranch {
                from: f,
                to: t,
                y: [ys + half_b + yi, -ys, -ys, ys + half_b + yj],
                kind: BranchKind::Line(k),
                ckt: br.ckt.clone(),
            });
        }
        for (k, tr) in case.transformers.iter().enumerate() {
            if tr.status == 0 {
                continue;
            }
            let ends: Vec<Option<usize>> = tr
                .buses
                .iter()
                .take(if tr.is_three_winding() { 3 } else { 2 })
                .map(|n| index.get(n).copied())
                .collect();
            if ends.iter().any(Option::is_none) {
                dropped += 1;
                continue;
            }
            let ends: Vec<usize> = ends.into_iter().flatten().collect();
            if tr.is_three_winding() {
                let star = buses.len();
                let w1 = &buses[ends[0]];
                index.insert(next_star, star);
                buses.push(NetBus {
                    number: next_star,
                    name: format!(
                        "STAR {}-{}-{} {}",
                        tr.buses[0], tr.buses[1], tr.buses[2], tr.ckt
                    ),
                    base_kv: 1.0,
                    area: w1.area,
                    zone: w1.zone,
                    kind: BusKind::Pq,
                    vm_pu: tr.star.0,
                    va_rad: tr.star.1.to_radians(),
                    origin: BusOrigin::Star { transformer: k },
                    island: 0,
                });
                next_star += 1;
                for (w, y) in self
                    .three_winding(tr, &ends, &buses)?
                    .into_iter()
                    .enumerate()
                {
                    // STAT 2, 3, 4 take winding 2, 3, 1 out of service.
                    let out = matches!((tr.status, w), (2, 1) | (3, 2) | (4, 0));
                    if !out {
                        branches.push(NetBranch {
                            from: ends[w],
                            to: star,
                            y,
                            kind: BranchKind::TransformerWinding(k, w as u8 + 1),
                            ckt: tr.ckt.clone(),
                        });
                    }
                }
            } else {
                let y = self.two_winding(tr, ends[0], ends[1], &buses)?;
                branches.push(NetBranch {
                    from: ends[0],
                    to: ends[1],
                    y,
                    kind: BranchKind::Transformer(k),
                    ckt: tr.ckt.clone(),
                });
            }
        }
        if dropped > 0 {
            self.warnings.push(format!(
                "{dropped} in-service branch(es) touching isolated buses left out"
            ));
        }

        let n = buses.len();
        let mut bus_shunt_pu = vec![C64::new(0.0, 0.0); n];
        for s in &case.fixed_shunts {
            if let (true, Some(&i)) = (s.in_service, index.get(&s.bus)) {
                bus_shunt_pu[i] += C64::new(s.g_mw, s.b_mvar) / sbase;
            }
        }
        for s in &case.switched_shunts {
            if let (true, Some(&i)) = (s.in_service, index.get(&s.bus)) {
                bus_shunt_pu[i] += C64::new(0.0, s.binit_mvar) / sbase;
            }
        }
        if !case.switched_shunts.is_empty() {
            self.warnings.push(format!(
                "{} switched shunt(s) held at BINIT (switching is not simulated)",
                case.switched_shunts.len()
            ));
        }
        let mut loads = Vec::with_capacity(case.loads.len());
        for (k, l) in case.loads.iter().enumerate() {
            if let (true, Some(&i)) = (l.in_service, index.get(&l.bus)) {
                loads.push(NetLoad {
                    bus: i,
                    case_index: k,
                    s_pu: C64::new(l.p_mw, l.q_mvar) / sbase,
                    i_pu: C64::new(l.ip_mw, l.iq_mvar) / sbase,
                    // PSS/E's YQ is negative for an inductive load, so the drawn Q is -YQ.
                    y_pu: C64::new(l.yp_mw, -l.yq_mvar) / sbase,
                });
            }
        }
        let mut gens = Vec::with_capacity(case.generators.len());
        for (k, g) in case.generators.iter().enumerate() {
            let Some(&i) = index.get(&g.bus) else {
                continue;
            };
            if !g.in_service {
                continue;
            }
            if g.reg_bus != 0 && g.reg_bus != g.bus {
                self.warnings.push(format!(
                    "{}:{}: generator {} '{}' regulates remote bus {}; modelled as regulating its own terminal",
                    case.source, g.line, g.bus, g.id, g.reg_bus
                ));
            }
            gens.push(NetGen {
                bus: i,
                case_index: k,
                id: g.id.clone(),
                zsource_pu: g.zsource_pu,
                p_pu: g.pg_mw / sbase,
                q_pu: g.qg_mvar / sbase,
                qmax_pu: g.qmax_mvar / sbase,
                qmin_pu: g.qmin_mvar / sbase,
                vs_pu: g.vs_pu,
                mbase_mva: g.mbase_mva,
            });
        }

        let islands = self.islands(&mut buses, &branches, &loads, &gens)?;
        Ok(Network {
            sbase_mva: sbase,
            base_frequency_hz: case.id.base_frequency_hz,
            buses,
            branches,
            bus_shunt_pu,
            loads,
            gens,
            islands,
            warnings: self.warnings,
            index,
        })
    }

    fn transformer_error(&self, tr: &Transformer, message: String) -> NetworkError {
        NetworkError::Transformer {
            file: self.case.source.clone(),
            line: tr.line,
            from: tr.buses[0],
            to: tr.buses[1],
            ckt: tr.ckt.clone(),
            message,
        }
    }

    /// Winding `w`'s ratio in pu of its bus base voltage, as a complex number with the phase shift.
    fn ratio(&self, tr: &Transformer, w: usize, bus_kv: f64) -> Result<C64, NetworkError> {
        let wd = &tr.windings[w];
        let needs_kv = tr.cw != WindingCode::RatioOfBusBase;
        if needs_kv && bus_kv <= 0.0 {
            return Err(self.transformer_error(
                tr,
                format!(
                    "winding {} needs a bus base voltage (CW != 1) but BASKV is 0",
                    w + 1
                ),
            ));
        }
        let nomv = if wd.nomv_kv > 0.0 { wd.nomv_kv } else { bus_kv };
        let mag = match tr.cw {
            WindingCode::RatioOfBusBase => wd.windv,
            // WINDV = 0 marks a defaulted winding voltage: the bus base voltage.
            WindingCode::Kilovolts if wd.windv == 0.0 => 1.0,
            WindingCode::Kilovolts => wd.windv / bus_kv,
            WindingCode::RatioOfNominal => wd.windv * nomv / bus_kv,
        };
        Ok(C64::from_polar(mag, wd.angle_deg.to_radians()))
    }

    /// A winding-pair impedance on the system base. `nomv_kv` and `bus_kv` give the winding
    /// voltage base and the bus base the impedance is referred to.
    fn pair_impedance(
        &self,
        tr: &Transformer,
        pair: usize,
        nomv_kv: f64,
        bus_kv: f64,
    ) -> Result<C64, NetworkError> {
        let p = tr.impedances[pair];
        let sbase = self.case.id.sbase_mva;
        let z = match tr.cz {
            ImpedanceCode::SystemBase => return Ok(C64::new(p.r, p.x)),
            ImpedanceCode::WindingBase => C64::new(p.r, p.x),
            ImpedanceCode::LoadLossWatts => {
                // R is the load loss in W at rated current: R_pu = P_loss / S_rated.
                let r = p.r / (1e6 * p.sbase_mva);
                if p.x < r {
                    return Err(self.transformer_error(
                        tr,
                        format!(
                            "CZ=3: impedance magnitude {} is below the loss resistance {r}",
                            p.x
                        ),
                    ));
                }
                C64::new(r, (p.x * p.x - r * r).sqrt())
            }
        };
        let v_ratio = if nomv_kv > 0.0 && bus_kv > 0.0 {
            nomv_kv / bus_kv
        } else {
            1.0
        };
        Ok(z * (sbase / p.sbase_mva) * v_ratio * v_ratio)
    }

    /// The magnetizing admittance on the system base (referred to winding 1).
    fn magnetizing(&self, tr: &Transformer, bus_kv: f64) -> C64 {
        match tr.cm {
            MagnetizingCode::SystemBase => C64::new(tr.mag1, tr.mag2),
            MagnetizingCode::NoLoadLoss => {
                let s_w = tr.impedances[0].sbase_mva;
                let g = tr.mag1 / (1e6 * s_w);
                let b = -(tr.mag2 * tr.mag2 - g * g).max(0.0).sqrt();
                let nomv = tr.windings[0].nomv_kv;
                let v_ratio = if nomv > 0.0 && bus_kv > 0.0 {
                    bus_kv / nomv
                } else {
                    1.0
                };
                C64::new(g, b) * (s_w / self.case.id.sbase_mva) * v_ratio * v_ratio
            }
        }
    }

    fn two_winding(
        &self,
        tr: &Transformer,
        i: usize,
        j: usize,
        buses: &[NetBus],
    ) -> Result<[C64; 4], NetworkError> {
        let kv_i = buses[i].base_kv;
        let kv_j = buses[j].base_kv;
        let t1 = self.ratio(tr, 0, kv_i)?;
        let t2 = self.ratio(tr, 1, kv_j)?.re;
        let z = self.pair_impedance(tr, 0, tr.windings[0].nomv_kv, kv_i)?;
        if z.norm() == 0.0 {
            return Err(self.transformer_error(tr, "zero series impedance".into()));
        }
        let ys = C64::new(1.0, 0.0) / z;
        let ym = self.magnetizing(tr, kv_i);
        let t1_sq = t1.norm_sqr();
        let (ym_ff, ym_tt) = match self.options.magnetizing {
            MagnetizingPlacement::SplitHalf => (ym * 0.5 / t1_sq, ym * 0.5 / (t2 * t2)),
            MagnetizingPlacement::AtBusI => (ym, C64::new(0.0, 0.0)),
        };
        Ok([
            ys / t1_sq + ym_ff,
            -ys / (t1.conj() * t2),
            -ys / (t1 * t2),
            ys / (t2 * t2) + ym_tt,
        ])
    }

    fn three_winding(
        &self,
        tr: &Transformer,
        ends: &[usize],
        buses: &[NetBus],
    ) -> Result<[[C64; 4]; 3], NetworkError> {
        let kv: Vec<f64> = ends.iter().map(|&e| buses[e].base_kv).collect();
        // Pair impedances 1-2, 2-3, 3-1 are referred to windings 1, 2, 3 respectively.
        let z12 = self.pair_impedance(tr, 0, tr.windings[0].nomv_kv, kv[0])?;
        let z23 = self.pair_impedance(tr, 1, tr.windings[1].nomv_kv, kv[1])?;
        let z31 = self.pair_impedance(tr, 2, tr.windings[2].nomv_kv, kv[2])?;
        let zs = [
            (z12 + z31 - z23) * 0.5,
            (z12 + z23 - z31) * 0.5,
            (z31 + z23 - z12) * 0.5,
        ];
        let ym = self.magnetizing(tr, kv[0]);
        let mut out = [[C64::new(0.0, 0.0); 4]; 3];
        for w in 0..3 {
            let t = self.ratio(tr, w, kv[w])?;
            if zs[w].norm() == 0.0 {
                return Err(self
                    .transformer_error(tr, format!("winding {} has zero star impedance", w + 1)));
            }
            let ys = C64::new(1.0, 0.0) / zs[w];
            let t_sq = t.norm_sqr();
            let mut yff = ys / t_sq;
            if w == 0 {
                yff += match self.options.magnetizing {
                    MagnetizingPlacement::SplitHalf => ym / t_sq,
                    MagnetizingPlacement::AtBusI => ym,
                };
            }
            out[w] = [yff, -ys / t.conj(), -ys / t, ys];
        }
        Ok(out)
    }

    fn islands(
        &mut self,
        buses: &mut [NetBus],
        branches: &[NetBranch],
        loads: &[NetLoad],
        gens: &[NetGen],
    ) -> Result<Vec<Island>, NetworkError> {
        let n = buses.len();
        let mut parent: Vec<usize> = (0..n).collect();
        fn find(p: &mut [usize], mut x: usize) -> usize {
            while p[x] != x {
                p[x] = p[p[x]];
                x = p[x];
            }
            x
        }
        for br in branches {
            let (a, b) = (find(&mut parent, br.from), find(&mut parent, br.to));
            if a != b {
                parent[a.max(b)] = a.min(b);
            }
        }
        let mut root_to_island = HashMap::new();
        let mut islands: Vec<Island> = Vec::new();
        for i in 0..n {
            let r = find(&mut parent, i);
            let id = *root_to_island.entry(r).or_insert_with(|| {
                islands.push(Island {
                    buses: Vec::new(),
                    swing_buses: Vec::new(),
                    energized: true,
                });
                islands.len() - 1
            });
            islands[id].buses.push(i);
            if buses[i].kind == BusKind::Swing {
                islands[id].swing_buses.push(i);
            }
            buses[i].island = id;
        }
        let mut has_injection = vec![false; islands.len()];
        for l in loads {
            has_injection[buses[l.bus].island] = true;
        }
        for g in gens {
            has_injection[buses[g.bus].island] = true;
        }
        for (k, isl) in islands.iter_mut().enumerate() {
            if !isl.swing_buses.is_empty() {
                continue;
            }
            if has_injection[k] {
                return Err(NetworkError::IslandWithoutSwing {
                    n_buses: isl.buses.len(),
                    example: buses[isl.buses[0]].number,
                });
            }
            isl.energized = false;
            self.warnings.push(format!(
                "island of {} bus(es) including bus {} has no swing bus, load or generation: left de-energized",
                isl.buses.len(),
                buses[isl.buses[0]].number
            ));
        }
        for isl in &islands {
            for &i in &isl.swing_buses {
                if !gens.iter().any(|g| g.bus == i) {
                    return Err(NetworkError::SwingWithoutGenerator {
                        bus: buses[i].number,
                    });
                }
            }
        }
        if islands.len() > 1 {
            self.warnings
                .push(format!("the network has {} islands", islands.len()));
        }
        Ok(islands)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::case::raw::read_raw;

    fn two_bus(xfmr_line1: &str, line2: &str, line3: &str, line4: &str) -> Network {
        let text = format!(
            "0, 100.0, 30
t
t
 1,'A', 230.0, 3, 0.0, 0.0, 1, 1, 1.0, 0.0, 1
 2,'B', 115.0, 1, 0.0, 0.0, 1, 1, 1.0, 0.0, 1
0 / bus
0 / load
 1,'1', 0.0, 0.0, 999, -999, 1.0
0 / gen
0 / branch
{xfmr_line1}
{line2}
{line3}
{line4}
0 / transformer
"
        );
        let case = read_raw(&text, "x.raw").unwrap();
        Network::from_case(&case, &NetworkOptions::default()).unwrap()
    }

    fn close(a: C64, b: C64) -> bool {
        (a - b).norm() < 1e-12 * (1.0 + b.norm())
    }

    #[test]
    fn off_nominal_transformer_ratio_is_on_bus_i() {
        // t1 = 1.05, 5 degrees; Z = j0.1; no magnetizing.
        let net = two_bus(
            " 1, 2, 0, '1', 1, 1, 1, 0, 0, 2, '', 1",
            " 0.0, 0.1, 100.0",
            " 1.05, 0, 5.0",
            " 1.0, 0",
        );
        let y = net.branches[0].y;
        let ys = C64::new(0.0, -10.0);
        let t = C64::from_polar(1.05, 5f64.to_radians());
        assert!(close(y[0], ys / (1.05 * 1.05)));
        assert!(close(y[1], -ys / t.conj()));
        assert!(close(y[2], -ys / t));
        assert!(close(y[3], ys));
    }

    #[test]
    fn winding_kv_and_winding_base_impedance() {
        // CW=2: WINDV1 = 241.5 kV on a 230 kV bus is t1 = 1.05; WINDV2 = 115 kV is t2 = 1.
        // CZ=2: X = 0.2 pu on 50 MVA and NOMV1 = 230 kV is 0.4 pu on 100 MVA.
        let net = two_bus(
            " 1, 2, 0, '1', 2, 2, 1, 0, 0, 2, '', 1",
            " 0.0, 0.2, 50.0",
            " 241.5, 230.0, 0.0",
            " 115.0, 115.0",
        );
        let y = net.branches[0].y;
        let ys = C64::new(0.0, -2.5);
        assert!(close(y[0], ys / (1.05 * 1.05)), "{:?}", y[0]);
        assert!(close(y[3], ys));
    }

    #[test]
    fn ratio_of_nominal_and_load_loss() {
        // CW=3: WINDV1 = 1.02 of NOMV1 = 225.4 kV on a 230 kV bus: t1 = 0.9996.
        // CZ=3: 50 kW load loss on 100 MVA gives R = 0.0005 pu, |Z| = 0.1.
        let net = two_bus(
            " 1, 2, 0, '1', 3, 3, 1, 0, 0, 2, '', 1",
            " 50000.0, 0.1, 100.0",
            " 1.02, 225.4, 0.0",
            " 1.0, 0.0",
        );
        let t1 = 1.02 * 225.4 / 230.0;
        let zr: f64 = 0.0005;
        let z = C64::new(zr, (0.01 - zr * zr).sqrt()) * (225.4f64 / 230.0).powi(2);
        let ys = C64::new(1.0, 0.0) / z;
        assert!(
            close(net.branches[0].y[0], ys / (t1 * t1)),
            "{:?}",
            net.branches[0].y[0]
        );
    }

    #[test]
    fn absent_winding_voltage_means_the_bus_base() {
        // CW=2 with WINDV left out on both windings: ratios of 1, so Y is that of Z = j0.1.
        let net = two_bus(
            " 1, 2, 0, '1', 2, 1, 1, 0, 0, 2, '', 1",
            " 0.0, 0.1, 100.0",
            " , 230.0, 0.0",
            " , 115.0",
        );
        let ys = C64::new(0.0, -10.0);
        assert!(close(net.branches[0].y[0], ys) && close(net.branches[0].y[3], ys));
    }

    #[test]
    fn magnetizing_split_half_behind_ratio() {
        let net = two_bus(
            " 1, 2, 0, '1', 1, 1, 1, 0.0, -0.04, 2, '', 1",
            " 0.0, 0.1, 100.0",
            " 1.1, 0, 0.0",
            " 1.0, 0",
        );
        let y = net.branches[0].y;
        let ys = C64::new(0.0, -10.0);
        assert!(close(y[0], (ys + C64::new(0.0, -0.02)) / 1.21));
        assert!(close(y[3], ys + C64::new(0.0, -0.02)));
    }
}

#[cfg(test)]
mod topology_tests {
    use super::*;
    use crate::case::raw::read_raw;

    const HEAD: &str = "0, 100.0, 33, 0, 1, 60.0\nt\nt\n";

    fn build(body: &str) -> Result<Network, NetworkError> {
        let case = read_raw(&format!("{HEAD}{body}"), "topo.raw").unwrap();
        Network::from_case(&case, &NetworkOptions::default())
    }

    #[test]
    fn islands_are_found_and_a_dead_island_is_reported() {
        // Buses 1-2 form a live island; 3-4 are connected to each other only and carry nothing.
        let net = build(
            " 1,'A', 230, 3, 1, 1, 1, 1.0, 0.0\n 2,'B', 230, 1, 1, 1, 1, 1.0, 0.0\n \
             3,'C', 230, 1, 1, 1, 1, 1.0, 0.0\n 4,'D', 230, 1, 1, 1, 1, 1.0, 0.0\n \
             5,'E', 230, 4, 1, 1, 1, 1.0, 0.0\n0 /\n 2,'1',1,1,1, 10.0, 1.0\n0 /\n0 /\n \
             1,'1', 0, 0, 99, -99, 1.0\n0 /\n 1, 2,'1', 0, 0.1, 0\n 3, 4,'1', 0, 0.1, 0\n \
             4, 5,'1', 0, 0.1, 0\n0 /\n",
        )
        .unwrap();
        // The IDE=4 bus and its branch are left out.
        assert_eq!(net.n_buses(), 4);
        assert_eq!(net.branches.len(), 2);
        assert_eq!(net.islands.len(), 2);
        assert!(net.islands[0].energized && !net.islands[1].energized);
        assert!(
            net.warnings.iter().any(|w| w.contains("left de-energized")),
            "{:?}",
            net.warnings
        );
        let sol = crate::powerflow::solve(&net, Default::default()).unwrap();
        assert!(sol.converged);
    }

    #[test]
    fn a_swing_bus_without_an_in_service_generator_is_an_error() {
        // Bus 1 is the swing bus; its only generator has STAT = 0.
        let err = build(
            " 1,'A', 230, 3, 1, 1, 1, 1.0, 0.0\n 2,'B', 230, 1, 1, 1, 1, 1.0, 0.0\n0 /\n \
             2,'1',1,1,1, 10.0, 1.0\n0 /\n0 /\n \
             1,'1', 10, 0, 99, -99, 1.0, 0, 100, 0, 1, 0, 0, 1, 0\n0 /\n \
             1, 2,'1', 0, 0.1, 0\n0 /\n",
        )
        .unwrap_err();
        assert_eq!(err.to_string(), "swing bus 1 has no in-service generator");
    }

    #[test]
    fn island_with_load_but_no_swing_is_an_error() {
        let err = build(
            " 1,'A', 230, 3, 1, 1, 1, 1.0, 0.0\n 2,'B', 230, 1, 1, 1, 1, 1.0, 0.0\n \
             3,'C', 230, 1, 1, 1, 1, 1.0, 0.0\n0 /\n 3,'1',1,1,1, 10.0, 1.0\n0 /\n0 /\n0 /\n \
             1, 2,'1', 0, 0.1, 0\n0 /\n",
        )
        .unwrap_err();
        assert_eq!(
            err.to_string(),
            "island of 1 buses (including bus 3) has load or generation but no swing bus"
        );
    }

    #[test]
    fn three_winding_transformer_gets_a_star_bus() {
        // Z12 = j0.1, Z23 = j0.2, Z31 = j0.15 on the system base: star X1 = 0.025, X2 = 0.075,
        // X3 = 0.125.
        let net = build(
            " 1,'A', 230, 3, 1, 1, 1, 1.0, 0.0\n 2,'B', 115, 1, 1, 1, 1, 1.0, 0.0\n \
             3,'C', 13.8, 1, 1, 1, 1, 1.0, 0.0\n0 /\n 3,'1',1,1,1, 20.0, 5.0\n0 /\n0 /\n \
             1,'1', 0, 0, 99, -99, 1.0\n0 /\n0 /\n \
             1, 2, 3, '1', 1, 1, 1, 0, 0, 2, 'T3', 1\n 0, 0.1, 100, 0, 0.2, 100, 0, 0.15, 100, 1.0, 0\n \
             1.0, 0, 0\n 1.0, 0, 0\n 1.0, 0, 0\n0 /\n",
        )
        .unwrap();
        assert_eq!(net.n_buses(), 4);
        let star = &net.buses[3];
        assert!(matches!(star.origin, BusOrigin::Star { transformer: 0 }));
        assert_eq!(star.number, 4);
        let x: Vec<f64> = net
            .branches
            .iter()
            .map(|b| (-C64::new(1.0, 0.0) / b.y[1]).im)
            .collect();
        for (got, want) in x.iter().zip([0.025, 0.075, 0.125]) {
            assert!((got - want).abs() < 1e-12, "{x:?}");
        }
        let sol = crate::powerflow::solve(&net, Default::default()).unwrap();
        assert!(sol.converged);
    }
}
