//! Quantities derived from a solved power flow: branch flows, losses, totals.

use num_complex::Complex64 as C64;
use serde::Serialize;

use super::PowerFlowSolution;
use crate::network::{BranchKind, Network};

/// Flow on one branch, MW and Mvar leaving each end into the branch.
#[derive(Debug, Clone, Serialize)]
pub struct BranchFlow {
    /// From bus number.
    pub from_bus: u32,
    /// To bus number.
    pub to_bus: u32,
    /// Circuit.
    pub ckt: String,
    /// `line`, `transformer` or `winding N`.
    pub kind: String,
    /// Active power into the branch at the from end, MW.
    pub p_from_mw: f64,
    /// Reactive power into the branch at the from end, Mvar.
    pub q_from_mvar: f64,
    /// Active power into the branch at the to end, MW.
    pub p_to_mw: f64,
    /// Reactive power into the branch at the to end, Mvar.
    pub q_to_mvar: f64,
    /// Active losses, MW.
    pub loss_mw: f64,
}

/// Flows on every branch.
pub fn branch_flows(net: &Network, sol: &PowerFlowSolution) -> Vec<BranchFlow> {
    let v = sol.voltages();
    let sb = net.sbase_mva;
    net.branches
        .iter()
        .map(|br| {
            let (vf, vt) = (v[br.from], v[br.to]);
            let s_f = vf * (br.y[0] * vf + br.y[1] * vt).conj() * sb;
            let s_t = vt * (br.y[2] * vf + br.y[3] * vt).conj() * sb;
            BranchFlow {
                from_bus: net.buses[br.from].number,
                to_bus: net.buses[br.to].number,
                ckt: br.ckt.clone(),
                kind: match br.kind {
                    BranchKind::Line(_) => "line".into(),
                    BranchKind::Transformer(_) => "transformer".into(),
                    BranchKind::TransformerWinding(_, w) => format!("winding {w}"),
                },
                p_from_mw: s_f.re,
                q_from_mvar: s_f.im,
                p_to_mw: s_t.re,
                q_to_mvar: s_t.im,
                loss_mw: s_f.re + s_t.re,
            }
        })
        .collect()
}

/// System totals of a solution.
#[derive(Debug, Clone, Serialize)]
pub struct Totals {
    /// Load actually drawn at the solved voltages (all ZIP parts), MW.
    pub load_mw: f64,
    /// Load reactive power, Mvar.
    pub load_mvar: f64,
    /// Generation, MW.
    pub gen_mw: f64,
    /// Generation, Mvar.
    pub gen_mvar: f64,
    /// Fixed-shunt active power drawn, MW.
    pub shunt_mw: f64,
    /// Series and shunt branch losses, MW.
    pub losses_mw: f64,
    /// Branch reactive losses (net of line charging), Mvar.
    pub losses_mvar: f64,
    /// Lowest voltage, pu, and its bus number.
    pub min_vm: (f64, u32),
    /// Highest voltage, pu, and its bus number.
    pub max_vm: (f64, u32),
}

/// Computes system totals.
pub fn totals(net: &Network, sol: &PowerFlowSolution) -> Totals {
    let sb = net.sbase_mva;
    let mut load = C64::new(0.0, 0.0);
    for l in &net.loads {
        let vm = sol.vm_pu[l.bus];
        load += (l.s_pu + l.i_pu * vm + l.y_pu * vm * vm) * sb;
    }
    let mut shunt = 0.0;
    for (i, y) in net.bus_shunt_pu.iter().enumerate() {
        shunt += y.re * sol.vm_pu[i] * sol.vm_pu[i] * sb;
    }
    let flows = branch_flows(net, sol);
    let losses = flows.iter().fold(C64::new(0.0, 0.0), |a, f| {
        a + C64::new(f.p_from_mw + f.p_to_mw, f.q_from_mvar + f.q_to_mvar)
    });
    let mut min_vm = (f64::INFINITY, 0);
    let mut max_vm = (f64::NEG_INFINITY, 0);
    for (i, b) in net.buses.iter().enumerate() {
        if !net.is_energized(i) {
            continue;
        }
        let vm = sol.vm_pu[i];
        if vm < min_vm.0 {
            min_vm = (vm, b.number);
        }
        if vm > max_vm.0 {
            max_vm = (vm, b.number);
        }
    }
    Totals {
        load_mw: load.re,
        load_mvar: load.im,
        gen_mw: sol.gen_p_pu.iter().sum::<f64>() * sb,
        gen_mvar: sol.gen_q_pu.iter().sum::<f64>() * sb,
        shunt_mw: shunt,
        losses_mw: losses.re,
        losses_mvar: losses.im,
        min_vm,
        max_vm,
    }
}
