//! `fidvr powerflow`.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{anyhow, Context};
use serde::Serialize;
use sim_core::case::raw::read_raw_file;
use sim_core::network::{MagnetizingPlacement, Network, NetworkOptions};
use sim_core::powerflow::report::{branch_flows, totals, BranchFlow};
use sim_core::powerflow::{BusControl, IterationRecord, LimitEvent, PowerFlow, PowerFlowOptions};
use sim_core::scenario::{OperatingPoint, PAPER_NAMES};

use crate::Failure;

/// Arguments of `fidvr powerflow`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The PSS/E RAW file (v30 or v33).
    #[arg(value_name = "RAW")]
    raw: PathBuf,
    /// Scale the case to one of the paper's operating points before solving: pf1 (100 %),
    /// pf2 (120 %), pf3 (135 %), pf4 (115 % generation, 150 % zone-1 load).
    #[arg(long, value_name = "NAME")]
    scenario: Option<String>,
    /// Enforce generator reactive limits (PV to PQ switching, and back).
    #[arg(long)]
    enforce_q_limits: bool,
    /// Start from 1 pu instead of the voltages stored in the case.
    #[arg(long)]
    flat_start: bool,
    /// Convergence tolerance on the largest P or Q mismatch, pu (1e-14 to 1: a tighter one is
    /// below the mismatch's rounding and never converges).
    #[arg(long, value_name = "PU", default_value_t = 1e-8, value_parser = parse_tolerance)]
    tolerance: f64,
    /// Newton iteration limit per solve (1 to 1000).
    #[arg(long, value_name = "N", default_value_t = 30, value_parser = clap::value_parser!(u16).range(1..=1000))]
    max_iterations: u16,
    /// Where transformer magnetizing admittance goes: split-half (ANDES, default) or at-bus-i.
    #[arg(long, value_name = "PLACEMENT", default_value = "split-half", value_parser = parse_placement)]
    magnetizing: MagnetizingPlacement,
    /// Print the full solution as JSON on stdout instead of the summary.
    #[arg(long)]
    json: bool,
    /// Also write bus results as CSV (bus, name, base_kv, zone, area, vm_pu, va_deg, control).
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
}

fn parse_placement(s: &str) -> Result<MagnetizingPlacement, String> {
    match s {
        "split-half" => Ok(MagnetizingPlacement::SplitHalf),
        "at-bus-i" => Ok(MagnetizingPlacement::AtBusI),
        _ => Err(format!("expected split-half or at-bus-i, got {s:?}")),
    }
}

#[derive(Serialize)]
struct JsonBus<'a> {
    id: u32,
    name: &'a str,
    base_kv: f64,
    zone: u32,
    area: u32,
    vm_pu: f64,
    va_deg: f64,
    control: BusControl,
}

#[derive(Serialize)]
struct JsonGen {
    bus: u32,
    id: String,
    p_mw: f64,
    q_mvar: f64,
    qmax_mvar: f64,
    qmin_mvar: f64,
}

#[derive(Serialize)]
struct JsonSolution<'a> {
    case: &'a str,
    scenario: Option<&'a str>,
    converged: bool,
    failure: Option<String>,
    iterations: usize,
    max_mismatch_pu: f64,
    total_load_mw: f64,
    total_load_mvar: f64,
    total_gen_mw: f64,
    total_gen_mvar: f64,
    losses_mw: f64,
    history: &'a [IterationRecord],
    limit_events: &'a [LimitEvent],
    warnings: Vec<String>,
    buses: Vec<JsonBus<'a>>,
    generators: Vec<JsonGen>,
    branches: Vec<BranchFlow>,
}

fn parse_tolerance(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(t) if (1e-14..=1.0).contains(&t) => Ok(t),
        _ => Err(format!(
            "expected a tolerance in pu from 1e-14 to 1, got {s:?}"
        )),
    }
}

/// Runs `fidvr powerflow`.
pub fn run(args: Args) -> Result<(), Failure> {
    let mut case = read_raw_file(&args.raw).map_err(|e| anyhow!(e))?;
    if let Some(name) = &args.scenario {
        let op = OperatingPoint::by_name(name).ok_or_else(|| {
            anyhow!(
                "unknown scenario {name:?}; expected one of {}",
                PAPER_NAMES.join(", ")
            )
        })?;
        case = op.build(&case).map_err(|e| anyhow!(e))?;
    }
    let options = NetworkOptions {
        magnetizing: args.magnetizing,
        ..NetworkOptions::default()
    };
    let net = Network::from_case(&case, &options).map_err(|e| anyhow!(e))?;
    for w in case.warnings.iter().chain(&net.warnings) {
        tracing::warn!("{w}");
    }
    let pf_options = PowerFlowOptions {
        tolerance_pu: args.tolerance,
        max_iterations: usize::from(args.max_iterations),
        enforce_q_limits: args.enforce_q_limits,
        flat_start: args.flat_start,
        ..PowerFlowOptions::default()
    };
    let mut pf = PowerFlow::new(&net, pf_options)
        .map_err(|e| anyhow!("cannot prepare the power flow: {e}"))?;
    let sol = pf.solve();
    let tot = totals(&net, &sol);

    if let Some(path) = &args.out {
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(path)
                .with_context(|| format!("cannot create {}", path.display()))?,
        );
        (|| -> std::io::Result<()> {
            writeln!(f, "bus,name,base_kv,zone,area,vm_pu,va_deg,control")?;
            for (i, b) in net.buses.iter().enumerate() {
                writeln!(
                    f,
                    "{},\"{}\",{},{},{},{:.8},{:.6},{}",
                    b.number,
                    b.name.replace('"', "'"),
                    b.base_kv,
                    b.zone,
                    b.area,
                    sol.vm_pu[i],
                    sol.va_rad[i].to_degrees(),
                    sol.control[i].as_str()
                )?;
            }
            f.flush()
        })()
        .with_context(|| format!("cannot write {}", path.display()))?;
    }

    let case_name = args.raw.display().to_string();
    if args.json {
        let out = JsonSolution {
            case: &case_name,
            scenario: args.scenario.as_deref(),
            converged: sol.converged,
            failure: sol.failure.as_ref().map(|f| f.to_string()),
            iterations: sol.iterations,
            max_mismatch_pu: sol.max_mismatch_pu,
            total_load_mw: tot.load_mw,
            total_load_mvar: tot.load_mvar,
            total_gen_mw: tot.gen_mw,
            total_gen_mvar: tot.gen_mvar,
            losses_mw: tot.losses_mw,
            history: &sol.history,
            limit_events: &sol.limit_events,
            warnings: case.warnings.iter().chain(&net.warnings).cloned().collect(),
            buses: net
                .buses
                .iter()
                .enumerate()
                .map(|(i, b)| JsonBus {
                    id: b.number,
                    name: &b.name,
                    base_kv: b.base_kv,
                    zone: b.zone,
                    area: b.area,
                    vm_pu: sol.vm_pu[i],
                    va_deg: sol.va_rad[i].to_degrees(),
                    control: sol.control[i],
                })
                .collect(),
            generators: net
                .gens
                .iter()
                .enumerate()
                .map(|(k, g)| {
                    let cg = &case.generators[g.case_index];
                    JsonGen {
                        bus: cg.bus,
                        id: cg.id.clone(),
                        p_mw: sol.gen_p_pu[k] * net.sbase_mva,
                        q_mvar: sol.gen_q_pu[k] * net.sbase_mva,
                        qmax_mvar: cg.qmax_mvar,
                        qmin_mvar: cg.qmin_mvar,
                    }
                })
                .collect(),
            branches: branch_flows(&net, &sol),
        };
        let stdout = std::io::stdout();
        let mut lock = stdout.lock();
        serde_json::to_writer_pretty(&mut lock, &out).context("cannot write JSON")?;
        writeln!(lock).ok();
    } else {
        let limited = sol
            .control
            .iter()
            .filter(|c| matches!(c, BusControl::PqAtQmax | BusControl::PqAtQmin))
            .count();
        println!(
            "case        {case_name}{}",
            args.scenario
                .as_ref()
                .map(|s| format!(" (scenario {s})"))
                .unwrap_or_default()
        );
        println!(
            "buses       {} ({} islands), {} branches, {} generators in service",
            net.n_buses(),
            net.islands.len(),
            net.branches.len(),
            net.gens.len()
        );
        println!(
            "converged   {} after {} Newton iterations, max mismatch {:.3e} pu{}",
            if sol.converged { "yes" } else { "NO" },
            sol.iterations,
            sol.max_mismatch_pu,
            if args.enforce_q_limits {
                format!(", {limited} generator bus(es) at a reactive limit")
            } else {
                String::new()
            }
        );
        println!(
            "load        {:.1} MW, {:.1} Mvar",
            tot.load_mw, tot.load_mvar
        );
        println!("generation  {:.1} MW, {:.1} Mvar", tot.gen_mw, tot.gen_mvar);
        println!("losses      {:.2} MW", tot.losses_mw);
        println!(
            "voltage     min {:.4} pu at bus {}, max {:.4} pu at bus {}",
            tot.min_vm.0, tot.min_vm.1, tot.max_vm.0, tot.max_vm.1
        );
    }
    if !sol.converged {
        let mut msg = format!(
            "the power flow did not converge ({}); mismatch history (round, iteration, max mismatch pu, bus):",
            sol.failure.as_ref().map_or_else(String::new, |f| f.to_string())
        );
        for h in &sol.history {
            msg.push_str(&format!(
                "\n  {} {:>3} {:.3e} {}",
                h.round, h.iteration, h.max_mismatch_pu, h.worst_bus
            ));
        }
        return Err(Failure::Computation(anyhow!(msg)));
    }
    Ok(())
}
