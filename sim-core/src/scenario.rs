//! Operating points: scaled load and generation of a base case.
//!
//! The paper's four power-flow scenarios (its table "Power flow scenarios") are
//! [`OperatingPoint::paper`]: 100 %; 120 % and 135 % of all load and generation; 115 % of all
//! generation with 150 % of the zone-1 load. Scaling acts on the case before the network is
//! built: loads in scope have every component (P and Q; constant power, current and admittance)
//! multiplied by the factor; in-service generators in scope that are not at a swing bus have
//! their scheduled active power multiplied; the swing bus picks up the rest in the power flow.
//! Reactive limits, machine bases and voltage setpoints are left as they are.

use serde::{Deserialize, Serialize};

use crate::case::{BusKind, Case};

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
        match k {
            1 => OperatingPoint {
                name: "pf1".into(),
                description: "100 % of all generation and load (the base case)".into(),
                load: all(1.0),
                generation: all(1.0),
            },
            2 => OperatingPoint {
                name: "pf2".into(),
                description: "120 % of all generation and load".into(),
                load: all(1.2),
                generation: all(1.2),
            },
            3 => OperatingPoint {
                name: "pf3".into(),
                description: "135 % of all generation and load".into(),
                load: all(1.35),
                generation: all(1.35),
            },
            4 => OperatingPoint {
                name: "pf4".into(),
                description: "115 % of all generation, 150 % of the zone-1 load".into(),
                load: vec![ScaleRule {
                    scope: Scope::Zones(vec![1]),
                    factor: 1.5,
                }],
                generation: all(1.15),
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

    /// Applies the scaling to `case` in place.
    pub fn apply(&self, case: &mut Case) {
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
        for g in &mut case.generators {
            let Some(&(zone, area, kind)) = bus_info.get(&g.bus) else {
                continue;
            };
            if !g.in_service || kind == BusKind::Swing {
                continue;
            }
            for rule in &self.generation {
                if in_scope(&rule.scope, g.bus, zone, area) {
                    g.pg_mw *= rule.factor;
                }
            }
        }
    }
}
