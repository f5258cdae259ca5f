//! Operating points: scaled load and generation of a base case.
//!
//! The paper's four power-flow scenarios (its table "Power flow scenarios") are
//! [`OperatingPoint::paper`]: 100 %; 120 % and 135 % of all load and generation; 115 % of all
//! generation with 150 % of the zone-1 load. Scaling acts on the case before the network is
//! built: loads in scope have every component (P and Q; constant power, current and admittance)
//! multiplied by the factor; in-service generators in scope that are not at a swing bus have
//! their scheduled active power multiplied; the swing bus picks up the rest in the power flow.
//! Fixed shunts can be scaled too: the shipped scaled files scale every fixed shunt (G and B) in
//! the load's scope by the load factor, as PSS/E's SCAL activity does when asked to, and the
//! paper's operating points here do the same so that they describe the same grid.
//! Voltage setpoints and machine bases are left as they are.
//!
//! Reactive limits: the base case's limits cannot carry the heavier operating points (with them
//! enforced, 38 of the 69 units of the 300-bus case reach Qmax at 120 % and the power flow has no
//! solution). The shipped scaled files (`hadrec/baseCases`) were evidently made by solving the
//! scaled case and then raising each unit's QT to 1.1 times its output where the output exceeded
//! QT. [`ReactiveLimits::Widen`] does the same, and the paper's operating points use it.

use serde::{Deserialize, Serialize};

use crate::case::{BusKind, Case};
use crate::network::{Network, NetworkError, NetworkOptions};
use crate::powerflow::{PowerFlow, PowerFlowOptions};

/// What happens to generator reactive limits when an operating point is built.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReactiveLimits {
    /// Keep the base case's QT and QB.
    Keep,
    /// Solve the scaled case without reactive limits, then move QT (QB) to `margin` times the
    /// unit's output wherever the output is above QT (below QB).
    Widen {
        /// Headroom factor; the shipped files use 1.1.
        margin: f64,
    },
}

/// Why an operating point could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ScenarioError {
    /// The scaled case does not form a network.
    #[error("operating point {name}: {cause}")]
    Network {
        /// Operating point.
        name: String,
        /// Cause (in the message, not the error's `source`: a chain printer would show it
        /// twice).
        cause: NetworkError,
    },
    /// The power flow used to widen the reactive limits did not converge.
    #[error("operating point {name}: the power flow without reactive limits did not converge ({reason})")]
    NotSolvable {
        /// Operating point.
        name: String,
        /// Cause.
        reason: String,
    },
}

/// Which loads or generators a rule applies to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Scope {
    /// Every element.
    All,
    /// Elements whose zone is listed (a load's own zone field; a generator's bus zone).
    Zones(Vec<u32>),
    /// Elements whose area is listed.
    Areas(Vec<u32>),
    /// Elements at the listed buses.
    Buses(Vec<u32>),
}

/// Multiply everything in `scope` by `factor`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScaleRule {
    /// What to scale.
    pub scope: Scope,
    /// The factor (1.2 = 120 %).
    pub factor: f64,
}

/// A named operating point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OperatingPoint {
    /// Name, e.g. `pf2`.
    pub name: String,
    /// Human description.
    pub description: String,
    /// Load rules, applied in order (factors multiply where scopes overlap).
    pub load: Vec<ScaleRule>,
    /// Generation rules.
    pub generation: Vec<ScaleRule>,
    /// Fixed-shunt rules (G and B together; scope by the shunt's bus).
    pub shunts: Vec<ScaleRule>,
    /// Reactive-limit treatment.
    pub reactive_limits: ReactiveLimits,
    /// How units with negative scheduled output (motor loads, pumps, HVDC equivalents) scale.
    pub negative_generation: NegativeGeneration,
}

/// How generators with negative `PG` are scaled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NegativeGeneration {
    /// Like any other unit: by the generation rules.
    AsGeneration,
    /// As load: by the load rules of their bus's zone/area (PSS/E SCAL's convention, and what the
    /// shipped 120 % and 135 % files show).
    AsLoad,
    /// Not scaled (what the shipped zone-1 file shows).
    Unchanged,
}

/// Names accepted by [`OperatingPoint::by_name`].
pub const PAPER_NAMES: [&str; 4] = ["pf1", "pf2", "pf3", "pf4"];

impl OperatingPoint {
    /// The paper's operating point `k` (1 to 4).
    ///
    /// # Panics
    /// If `k` is not 1, 2, 3 or 4.
    #[track_caller]
    pub fn paper(k: usize) -> OperatingPoint {
        let all = |f: f64| {
            vec![ScaleRule {
                scope: Scope::All,
                factor: f,
            }]
        };
        let widen = ReactiveLimits::Widen { margin: 1.1 };
        match k {
            1 => OperatingPoint {
                name: "pf1".into(),
                description: "100 % of all generation and load (the base case)".into(),
                load: all(1.0),
                generation: all(1.0),
                shunts: all(1.0),
                reactive_limits: ReactiveLimits::Keep,
                negative_generation: NegativeGeneration::AsLoad,
            },
            2 => OperatingPoint {
                name: "pf2".into(),
                description: "120 % of all generation and load".into(),
                load: all(1.2),
                generation: all(1.2),
                shunts: all(1.2),
                reactive_limits: widen,
                negative_generation: NegativeGeneration::AsLoad,
            },
            3 => OperatingPoint {
                name: "pf3".into(),
                description: "135 % of all generation and load".into(),
                load: all(1.35),
                generation: all(1.35),
                shunts: all(1.35),
                reactive_limits: widen,
                negative_generation: NegativeGeneration::AsLoad,
            },
            4 => OperatingPoint {
                name: "pf4".into(),
                description: "115 % of all generation, 150 % of the zone-1 load".into(),
                load: vec![ScaleRule {
                    scope: Scope::Zones(vec![1]),
                    factor: 1.5,
                }],
                generation: all(1.15),
                // The shipped zone-1 file scales neither shunts nor negative-output units.
                shunts: Vec::new(),
                reactive_limits: widen,
                negative_generation: NegativeGeneration::Unchanged,
            },
            _ => panic!("the paper has operating points 1 to 4, not {k}"),
        }
    }

    /// Looks up a paper operating point by name (`pf1` ... `pf4`).
    pub fn by_name(name: &str) -> Option<OperatingPoint> {
        PAPER_NAMES
            .iter()
            .position(|n| *n == name)
            .map(|k| OperatingPoint::paper(k + 1))
    }

    /// Builds the operating point from `base`: scaling, then the reactive-limit treatment.
    ///
    /// # Errors
    /// When widening needs a power flow and the scaled case cannot be solved.
    pub fn build(&self, base: &Case) -> Result<Case, ScenarioError> {
        let mut case = base.clone();
        self.scale(&mut case);
        if let ReactiveLimits::Widen { margin } = self.reactive_limits {
            let net = Network::from_case(&case, &NetworkOptions::default()).map_err(|cause| {
                ScenarioError::Network {
                    name: self.name.clone(),
                    cause,
                }
            })?;
            let sol = PowerFlow::new(&net, PowerFlowOptions::default())
                .map_err(|e| ScenarioError::NotSolvable {
                    name: self.name.clone(),
                    reason: e.to_string(),
                })?
                .solve();
            if !sol.converged {
                let reason = sol.failure.map_or_else(String::new, |f| f.to_string());
                return Err(ScenarioError::NotSolvable {
                    name: self.name.clone(),
                    reason,
                });
            }
            for (k, g) in net.gens.iter().enumerate() {
                let q_mvar = sol.gen_q_pu[k] * net.sbase_mva;
                let unit = &mut case.generators[g.case_index];
                if q_mvar > unit.qmax_mvar {
                    unit.qmax_mvar = margin * q_mvar;
                } else if q_mvar < unit.qmin_mvar {
                    unit.qmin_mvar = margin * q_mvar;
                }
            }
        }
        Ok(case)
    }

    /// Applies only the load and generation scaling to `case`, in place.
    pub fn scale(&self, case: &mut Case) {
        let bus_info: std::collections::HashMap<u32, (u32, u32, BusKind)> = case
            .buses
            .iter()
            .map(|b| (b.number, (b.zone, b.area, b.kind)))
            .collect();
        let in_scope = |scope: &Scope, bus: u32, zone: u32, area: u32| match scope {
            Scope::All => true,
            Scope::Zones(z) => z.contains(&zone),
            Scope::Areas(a) => a.contains(&area),
            Scope::Buses(b) => b.contains(&bus),
        };
        for l in &mut case.loads {
            for rule in &self.load {
                if in_scope(&rule.scope, l.bus, l.zone, l.area) {
                    let f = rule.factor;
                    l.p_mw *= f;
                    l.q_mvar *= f;
                    l.ip_mw *= f;
                    l.iq_mvar *= f;
                    l.yp_mw *= f;
                    l.yq_mvar *= f;
                }
            }
        }
        for sh in &mut case.fixed_shunts {
            let Some(&(zone, area, _)) = bus_info.get(&sh.bus) else {
                continue;
            };
            for rule in &self.shunts {
                if in_scope(&rule.scope, sh.bus, zone, area) {
                    sh.g_mw *= rule.factor;
                    sh.b_mvar *= rule.factor;
                }
            }
        }
        for g in &mut case.generators {
            let Some(&(zone, area, kind)) = bus_info.get(&g.bus) else {
                continue;
            };
            if !g.in_service || kind == BusKind::Swing {
                continue;
            }
            let rules = match self.negative_generation {
                NegativeGeneration::AsLoad if g.pg_mw < 0.0 => &self.load,
                NegativeGeneration::Unchanged if g.pg_mw < 0.0 => continue,
                _ => &self.generation,
            };
            for rule in rules {
                if in_scope(&rule.scope, g.bus, zone, area) {
                    g.pg_mw *= rule.factor;
                }
            }
        }
    }
}

/// A fault scenario of the paper's training or test set: an operating point and a three-phase
/// fault. Its identifier, e.g. `train/pf2/bus23`, is stable and usable on the command line and
/// in configuration files.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaultScenario {
    /// `train/pf2/bus23`.
    pub id: String,
    /// Operating point name (`pf1` ... `pf4`).
    pub operating_point: String,
    /// Faulted bus; `None`: no fault (the operating point at rest, for checking that it is an
    /// equilibrium; the times still define "clearing" for the reward and the rules).
    pub fault_bus: Option<u32>,
    /// Fault start, s.
    pub fault_start_s: f64,
    /// Fault duration, s.
    pub fault_duration_s: f64,
}

/// The paper's training fault buses (its table "Bus indices of fault locations").
pub const TRAINING_FAULT_BUSES: [u32; 9] = [3, 5, 12, 2, 8, 15, 17, 23, 26];

/// The paper's test fault buses: the nine training buses and 25 more.
pub const TEST_FAULT_BUSES: [u32; 34] = [
    3, 5, 12, 2, 8, 15, 17, 23, 26, 1, 4, 6, 7, 9, 10, 11, 13, 14, 16, 19, 20, 21, 22, 25, 87, 102,
    89, 125, 160, 320, 150, 123, 131, 130,
];

/// Which of the paper's scenario sets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScenarioSet {
    /// 4 operating points x 9 buses, faults at 1.0 s for 0.1 s: 36 scenarios.
    Train,
    /// 4 operating points x 34 buses, faults at 0.5 s for 0.08 s: 136 scenarios. The fault
    /// clears at 0.58 s, between two 1/240 s grid points: the simulator takes a partial step
    /// that ends on it.
    Test,
}

impl ScenarioSet {
    /// The set's name as used in identifiers.
    pub fn name(self) -> &'static str {
        match self {
            ScenarioSet::Train => "train",
            ScenarioSet::Test => "test",
        }
    }

    /// Parses `train` or `test`.
    pub fn from_name(name: &str) -> Option<ScenarioSet> {
        match name {
            "train" => Some(ScenarioSet::Train),
            "test" => Some(ScenarioSet::Test),
            _ => None,
        }
    }

    /// The scenarios, operating point by operating point, buses in the paper's order.
    pub fn scenarios(self) -> Vec<FaultScenario> {
        let (buses, start, duration): (&[u32], f64, f64) = match self {
            ScenarioSet::Train => (&TRAINING_FAULT_BUSES, 1.0, 0.1),
            ScenarioSet::Test => (&TEST_FAULT_BUSES, 0.5, 0.08),
        };
        PAPER_NAMES
            .iter()
            .flat_map(|op| {
                buses.iter().map(move |&bus| FaultScenario {
                    id: format!("{}/{op}/bus{bus}", self.name()),
                    operating_point: op.to_string(),
                    fault_bus: Some(bus),
                    fault_start_s: start,
                    fault_duration_s: duration,
                })
            })
            .collect()
    }
}

impl FaultScenario {
    /// Looks a scenario up by identifier (`train/pf2/bus23`, or `pf3/no-fault`).
    pub fn by_id(id: &str) -> Option<FaultScenario> {
        if let Some(op) = id.strip_suffix("/no-fault") {
            return FaultScenario::no_fault(op);
        }
        let set = ScenarioSet::from_name(id.split('/').next()?)?;
        set.scenarios().into_iter().find(|s| s.id == id)
    }

    /// An operating point without a fault (`pf3/no-fault`), with the training set's fault
    /// times (1.0 s, 0.1 s) as the nominal clearing time of the reward and the rules.
    pub fn no_fault(operating_point: &str) -> Option<FaultScenario> {
        OperatingPoint::by_name(operating_point)?;
        Some(FaultScenario {
            id: format!("{operating_point}/no-fault"),
            operating_point: operating_point.to_string(),
            fault_bus: None,
            fault_start_s: 1.0,
            fault_duration_s: 0.1,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_paper_has_36_training_and_136_test_scenarios() {
        let train = ScenarioSet::Train.scenarios();
        let test = ScenarioSet::Test.scenarios();
        assert_eq!((train.len(), test.len()), (36, 136));
        let ids: std::collections::HashSet<&str> = test.iter().map(|s| s.id.as_str()).collect();
        assert_eq!(ids.len(), 136, "identifiers are unique");
        let s = FaultScenario::by_id("train/pf2/bus23").unwrap();
        assert_eq!(
            (
                s.operating_point.as_str(),
                s.fault_bus,
                s.fault_start_s,
                s.fault_duration_s
            ),
            ("pf2", Some(23), 1.0, 0.1)
        );
        let t = FaultScenario::by_id("test/pf4/bus130").unwrap();
        assert_eq!((t.fault_start_s, t.fault_duration_s), (0.5, 0.08));
        assert!(
            FaultScenario::by_id("train/pf2/bus87").is_none(),
            "bus 87 is a test-only bus"
        );
        assert!(FaultScenario::by_id("val/pf1/bus3").is_none());
        let flat = FaultScenario::by_id("pf3/no-fault").unwrap();
        assert_eq!(
            (flat.operating_point.as_str(), flat.fault_bus),
            ("pf3", None)
        );
        assert!(FaultScenario::by_id("pf9/no-fault").is_none());
    }
}
