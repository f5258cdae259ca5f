//! `fidvr simulate`: a dynamic simulation of a case with a fault, written as CSV, JSON and a
//! voltage plot.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{anyhow, Context};
use serde::Serialize;
use sim_core::case::dyr::{read_dyr_file, DyrOptions};
use sim_core::case::raw::read_raw_file;
use sim_core::dynamics::{DynamicOptions, Event, InitWarning, Recorder, RunStats, Simulator};
use sim_core::models::genrou::GenrouForm;
use sim_core::network::{Network, NetworkOptions};
use sim_core::powerflow::{PowerFlow, PowerFlowOptions};
use sim_core::scenario::{FaultScenario, OperatingPoint};

use crate::plot::{plot_voltages, Envelope};
use crate::Failure;

/// Arguments of `fidvr simulate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The PSS/E RAW file (required without --policy; with it, replaces the config's case).
    #[arg(long, value_name = "RAW")]
    pub(crate) case: Option<PathBuf>,
    /// The PSS/E DYR file (as --case).
    #[arg(long, value_name = "DYR")]
    pub(crate) dyr: Option<PathBuf>,
    /// Run the FIDVR environment (composite loads, load shedding, reward) under this control
    /// policy: `none`, `uvls`, `threshold`, `mpc`, or a trained policy file (`policy.json` of
    /// `fidvr train`).
    #[arg(long, value_name = "POLICY")]
    pub(crate) policy: Option<String>,
    /// With --policy: run the operating point (`--scenario pf3`, or a scenario's) without any
    /// fault, to check that it is an equilibrium.
    #[arg(long)]
    pub(crate) no_fault: bool,
    /// The environment config for --policy: `rlgc` (default), `paper`, or a TOML file.
    #[arg(long, value_name = "NAME|FILE")]
    pub(crate) env_config: Option<String>,
    /// A scenario: an operating point (pf1 ... pf4, by scaling the case) or a fault scenario of
    /// the paper's sets (`train/pf2/bus23`, see `fidvr scenarios`), which also sets the fault.
    #[arg(long, value_name = "NAME")]
    pub(crate) scenario: Option<String>,
    /// Bus of a three-phase fault (none: a flat run).
    #[arg(long, value_name = "BUS")]
    pub(crate) fault_bus: Option<u32>,
    /// Fault start, s.
    #[arg(long, value_name = "S", default_value_t = 1.0)]
    pub(crate) fault_start: f64,
    /// Fault duration, s.
    #[arg(long, value_name = "S", default_value_t = 0.1)]
    pub(crate) fault_duration: f64,
    /// Fault resistance, pu on the system base.
    #[arg(long, value_name = "PU", default_value_t = 0.0)]
    pub(crate) fault_r: f64,
    /// Fault reactance, pu on the system base (essentially a bolted fault by default).
    #[arg(long, value_name = "PU", default_value_t = 1e-6)]
    pub(crate) fault_x: f64,
    /// End time, s.
    #[arg(long, value_name = "S", default_value_t = 10.0, value_parser = parse_time)]
    pub(crate) t_end: f64,
    /// Integration step, s (a fraction such as 1/240 or a decimal); events between grid points get a partial step.
    #[arg(long, value_name = "S", default_value = "1/240", value_parser = parse_time)]
    pub(crate) dt: f64,
    /// Solve the initial power flow without generator reactive limits.
    #[arg(long)]
    pub(crate) no_q_limits: bool,
    /// Move exciter and governor limits violated by the initial condition to the initial value
    /// (the FIDVR environment does so by default; see its `initial_limits`).
    #[arg(long)]
    pub(crate) relax_limits: bool,
    /// GENROU equation forms: psse (default) or andes (no speed in the torque).
    #[arg(long, value_name = "FORM", default_value = "psse", value_parser = parse_form)]
    pub(crate) genrou_form: GenrouForm,
    /// Skip DYR records of unknown models (with a warning) instead of failing.
    #[arg(long)]
    pub(crate) skip_unknown_models: bool,
    /// Connect the DYR's ACMTBLU1 records as single-phase A/C motors on their loads
    /// (otherwise those loads stay constant impedance).
    #[arg(long)]
    pub(crate) motors: bool,
    /// Simulate even when the initial state is not an equilibrium of the network (its
    /// initial voltages miss the power flow's by more than 1e-4 pu: a machine without a
    /// dynamic model, a model that cannot hold its operating point, ...).
    #[arg(long)]
    pub(crate) allow_off_equilibrium: bool,
    /// Output directory (created if needed).
    #[arg(long, value_name = "DIR")]
    pub(crate) out: PathBuf,
}

pub(crate) fn parse_time(s: &str) -> Result<f64, String> {
    let v = match s.split_once('/') {
        Some((a, b)) => {
            let a: f64 = a
                .trim()
                .parse()
                .map_err(|_| format!("bad numerator in {s:?}"))?;
            let b: f64 = b
                .trim()
                .parse()
                .map_err(|_| format!("bad denominator in {s:?}"))?;
            a / b
        }
        None => s
            .trim()
            .parse()
            .map_err(|_| format!("expected seconds like 1/240 or 0.005, got {s:?}"))?,
    };
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(format!("a positive time is needed, got {s:?}"))
    }
}

/// The most simulation threads, or in-process workers, a command takes. Each thread owns a
/// prepared environment (a simulator per operating point, built when its first task comes)
/// and runs one episode at a time, and a worker leases two tasks per thread, so threads
/// beyond the cores only wait while costing an environment each; `--threads 100000` (a typo)
/// spawned that many and never got going. 1024 is above the hardware threads of any one node
/// these run on (two 128-core sockets with SMT give 512). The bound is fixed, not relative to
/// `available_parallelism`: results never depend on the count, a container may see fewer CPUs
/// than its operator means to use (quotas round down), and a command line valid on one
/// machine should be valid on every other.
pub(crate) const MAX_THREADS: usize = 1024;

/// A count from 1 to [`MAX_THREADS`] of `what` (singular; the error says what was expected).
fn parse_bounded_count(s: &str, what: &str) -> Result<usize, String> {
    match s.trim().parse::<u64>() {
        Ok(0) => Err(format!("expected at least 1 {what}, got 0")),
        Ok(n) if n <= MAX_THREADS as u64 => Ok(n as usize),
        Ok(n) => Err(format!("expected at most {MAX_THREADS} {what}s, got {n}")),
        Err(_) => Err(format!(
            "expected a whole number of {what}s from 1 to {MAX_THREADS}, got {s:?}"
        )),
    }
}

/// The default thread count: every core the process may use, at most [`MAX_THREADS`] (the
/// bound an explicit `--threads` has).
pub(crate) fn all_cores() -> usize {
    std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(MAX_THREADS)
}

/// `--threads`: 1 to [`MAX_THREADS`] simulation threads.
pub(crate) fn parse_threads(s: &str) -> Result<usize, String> {
    parse_bounded_count(s, "thread")
}

/// `--workers`: 1 to [`MAX_THREADS`] in-process workers (each needs a thread).
pub(crate) fn parse_workers(s: &str) -> Result<usize, String> {
    parse_bounded_count(s, "worker")
}

/// The largest difference between the network's voltages from the machines' initial states
/// and the power flow's that still counts as an equilibrium, pu (the shipped cases start
/// within 1e-9).
const EQUILIBRIUM_TOLERANCE_PU: f64 = 1e-4;

/// The most steps a plain simulation runs (ten days at the default 1/240 s: more is a typo).
const MAX_STEPS: f64 = 2e8;

/// The most memory the recording of a plain simulation may take, bytes.
const MAX_RECORD_BYTES: f64 = 8e9;

/// Refuses a run whose step count is absurd or cannot be counted.
fn check_run_length(t_end: f64, dt: f64) -> Result<(), Failure> {
    if dt > t_end {
        return Err(Failure::Input(anyhow!(
            "--dt {dt} s is longer than --t-end {t_end} s"
        )));
    }
    let steps = (t_end / dt).round();
    if !(steps <= MAX_STEPS) {
        return Err(Failure::Input(anyhow!(
            "--t-end {t_end:e} s at --dt {dt:e} s is {steps:.3e} steps, more than {MAX_STEPS:e}; shorten the run or take a longer step"
        )));
    }
    Ok(())
}

/// Refuses a recording that would not fit in memory (voltages of every bus and two values of
/// every machine at every step), before allocating it; `remedy` says which settings make it
/// smaller.
pub(crate) fn check_record_size(
    steps: u64,
    buses: usize,
    machines: usize,
    remedy: &str,
) -> Result<(), Failure> {
    let per_sample = 8.0 + 4.0 * buses as f64 + 16.0 * machines as f64;
    let bytes = (steps as f64 + 1.0) * per_sample;
    if bytes > MAX_RECORD_BYTES {
        return Err(Failure::Input(anyhow!(
            "recording {steps} steps of {buses} buses and {machines} machines needs {:.1} GB (at most {:.0} GB): {remedy}",
            bytes / 1e9,
            MAX_RECORD_BYTES / 1e9
        )));
    }
    Ok(())
}

/// Refuses a fault that would not happen or means nothing.
fn check_fault(args: &Args) -> Result<(), Failure> {
    let bad = |what: String| Err(Failure::Input(anyhow!(what)));
    if !(args.fault_start >= 0.0 && args.fault_start < args.t_end) {
        return bad(format!(
            "--fault-start {} s: the fault must start at or after t = 0 and before --t-end {} s",
            args.fault_start, args.t_end
        ));
    }
    if !(args.fault_duration > 0.0 && args.fault_duration.is_finite()) {
        return bad(format!(
            "--fault-duration {} s: a positive duration is needed",
            args.fault_duration
        ));
    }
    let (r, x) = (args.fault_r, args.fault_x);
    if !(r >= 0.0 && r.is_finite() && x >= 0.0 && x.is_finite()) || (r == 0.0 && x == 0.0) {
        return bad(format!(
            "--fault-r {r} and --fault-x {x} pu: finite, non-negative, and not both zero"
        ));
    }
    Ok(())
}

fn parse_form(s: &str) -> Result<GenrouForm, String> {
    match s {
        "psse" => Ok(GenrouForm::PSSE),
        "andes" => Ok(GenrouForm::ANDES),
        _ => Err(format!("expected psse or andes, got {s:?}")),
    }
}

#[derive(Serialize)]
struct Summary<'a> {
    case: String,
    dyr: String,
    scenario: Option<&'a str>,
    events: Vec<Event>,
    dt_s: f64,
    t_end_s: f64,
    wall_time_s: f64,
    steps: usize,
    /// The partitioned scheme solves the linear network directly: no Newton iterations.
    newton_iterations: usize,
    network_solves: usize,
    refactorizations: usize,
    stats: RunStats,
    init_mismatch_pu: f64,
    init_warnings: &'a [InitWarning],
    min_voltage_pu: f64,
    min_voltage_bus: u32,
    min_voltage_time_s: f64,
    n_buses: usize,
    n_machines: usize,
    n_motors: usize,
}

/// Runs `fidvr simulate` without `--policy`: a plain dynamic simulation (`main` sends the
/// environment's episodes elsewhere).
pub fn run(mut args: Args) -> Result<(), Failure> {
    if args.no_fault {
        return Err(Failure::Input(anyhow!(
            "--no-fault is for the FIDVR environment (with --policy); a plain simulation without --fault-bus has no fault"
        )));
    }
    let (Some(case_path), Some(dyr_path)) = (args.case.clone(), args.dyr.clone()) else {
        return Err(Failure::Input(anyhow!(
            "give --case and --dyr (or --policy to run the FIDVR environment on its config's case)"
        )));
    };
    check_run_length(args.t_end, args.dt)?;
    let mut case = read_raw_file(&case_path).map_err(|e| anyhow!(e))?;
    if let Some(name) = args.scenario.clone() {
        let op_name = if name.contains('/') {
            let s = FaultScenario::by_id(&name).ok_or_else(|| {
                anyhow!("unknown scenario {name:?}; `fidvr scenarios --set train|test` lists them")
            })?;
            if args.fault_bus.is_some() {
                return Err(Failure::Input(anyhow!(
                    "--scenario {name} sets the fault; do not also give --fault-bus"
                )));
            }
            args.fault_bus = s.fault_bus;
            args.fault_start = s.fault_start_s;
            args.fault_duration = s.fault_duration_s;
            s.operating_point
        } else {
            name.clone()
        };
        let op = OperatingPoint::by_name(&op_name).ok_or_else(|| {
            anyhow!("unknown scenario {name:?}; expected pf1 ... pf4 or a scenario id")
        })?;
        case = op.build(&case).map_err(|e| anyhow!(e))?;
    }
    let dyr = read_dyr_file(
        &dyr_path,
        DyrOptions {
            skip_unknown: args.skip_unknown_models,
        },
    )
    .map_err(|e| anyhow!(e))?;
    for w in case.warnings.iter().chain(&dyr.warnings) {
        tracing::warn!("{w}");
    }
    let net = Network::from_case(&case, &NetworkOptions::default()).map_err(|e| anyhow!(e))?;
    let pf = PowerFlow::new(
        &net,
        PowerFlowOptions {
            enforce_q_limits: !args.no_q_limits,
            ..Default::default()
        },
    )
    .map_err(|e| anyhow!("cannot prepare the power flow: {e}"))?
    .solve();
    if !pf.converged {
        return Err(Failure::Computation(anyhow!(
            "the initial power flow did not converge ({})",
            pf.failure.map_or_else(String::new, |f| f.to_string())
        )));
    }
    let options = DynamicOptions {
        dt: args.dt,
        relax_violated_limits: args.relax_limits,
        genrou_form: args.genrou_form,
        ..Default::default()
    };
    let motors = if args.motors {
        sim_core::dynamics::acmtblu1_motors(&case, &dyr).map_err(|e| anyhow!(e))?
    } else {
        Vec::new()
    };
    let mut sim =
        Simulator::with_motors(&net, &pf, &dyr, options, &motors).map_err(|e| anyhow!(e))?;
    // Records the simulation ignores come in families (47 CMLDBLU2 records): one line each.
    let mut ignored: Vec<(&str, &str, Vec<&str>)> = Vec::new();
    for w in sim.warnings() {
        match w.message.split_once(": ignored: ") {
            Some((_, why)) if w.violation.is_none() => {
                match ignored.iter_mut().find(|g| g.0 == w.model && g.1 == why) {
                    Some(g) => g.2.push(&w.unit),
                    None => ignored.push((&w.model, why, vec![&w.unit])),
                }
            }
            _ => tracing::warn!("{} {} {}: {}", w.unit, w.model, w.parameter, w.message),
        }
    }
    for (model, why, units) in &ignored {
        let shown: Vec<&str> = units.iter().take(5).copied().collect();
        tracing::warn!(
            "{} {model} record(s) ignored ({}{}): {why}",
            units.len(),
            shown.join(", "),
            if units.len() > shown.len() {
                ", ..."
            } else {
                ""
            }
        );
    }
    let mismatch = sim.init_mismatch();
    if mismatch > EQUILIBRIUM_TOLERANCE_PU && !args.allow_off_equilibrium {
        return Err(Failure::Input(anyhow!(
            "the initial state is not an equilibrium: the machines' initial injections put the network's voltages {mismatch:.3e} pu away from the power flow's (at most {EQUILIBRIUM_TOLERANCE_PU:e} pu expected; a generator without a dynamic model in {}, or a model that cannot hold its operating point); --allow-off-equilibrium simulates it anyway",
            dyr_path.display()
        )));
    }
    if args.fault_bus.is_some() {
        check_fault(&args)?;
    }
    let mut events = Vec::new();
    if let Some(bus) = args.fault_bus {
        events.extend(Event::fault(
            bus,
            args.fault_start,
            args.fault_duration,
            args.fault_r,
            args.fault_x,
        ));
    }
    sim.schedule(&events).map_err(|e| anyhow!(e))?;

    let n_steps = (args.t_end / args.dt).round() as u64;
    let n = net.n_buses();
    let n_m = sim.n_machines();
    check_record_size(n_steps, n, n_m, "shorten --t-end or take a longer --dt")?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let bar = indicatif::ProgressBar::new(n_steps);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} steps, t = {msg} s, eta {eta}",
        )
        .map_err(|e| anyhow!(e))?,
    );
    let mut rec = Recorder::new(&sim, n_steps as usize + 1);
    let started = Instant::now();
    let result = sim.run(args.t_end, |s| {
        rec.record(s);
        if rec.times().len().is_multiple_of(24) {
            bar.set_position(rec.times().len() as u64 - 1);
            bar.set_message(format!("{:.2}", s.time()));
        }
    });
    let wall = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let stats = sim.stats();

    write_voltages(&args.out.join("voltages.csv"), &net, &rec)?;
    write_machines(&args.out.join("machines.csv"), &sim, &rec)?;
    let envelope = args
        .fault_bus
        .map(|_| Envelope::reference(args.fault_start + args.fault_duration));
    let observed: Vec<usize> = (0..n).filter(|&i| net.is_energized(i)).collect();
    plot_voltages(
        &args.out.join("voltages.png"),
        rec.times(),
        rec.voltages(),
        n,
        &observed,
        envelope.as_ref(),
        &format!(
            "{}{}: bus voltages, {}",
            case_path.file_name().map_or_else(
                || case_path.display().to_string(),
                |f| f.to_string_lossy().into_owned()
            ),
            args.scenario
                .as_deref()
                .map_or(String::new(), |s| format!(" ({s})")),
            match args.fault_bus {
                Some(b) => format!(
                    "fault at bus {b} from {} s to {} s",
                    args.fault_start,
                    args.fault_start + args.fault_duration
                ),
                None => "no fault".to_string(),
            }
        ),
    )
    .context("cannot draw voltages.png")?;
    let lowest = rec.lowest_voltage();
    let summary = Summary {
        case: case_path.display().to_string(),
        dyr: dyr_path.display().to_string(),
        scenario: args.scenario.as_deref(),
        events,
        dt_s: args.dt,
        t_end_s: args.t_end,
        wall_time_s: wall,
        steps: stats.steps,
        newton_iterations: 0,
        network_solves: stats.network_solves,
        refactorizations: stats.factorizations,
        stats,
        init_mismatch_pu: sim.init_mismatch(),
        init_warnings: sim.warnings(),
        min_voltage_pu: lowest.pu,
        min_voltage_bus: net.buses.get(lowest.bus_idx).map_or(0, |b| b.number),
        min_voltage_time_s: lowest.time_s,
        n_buses: n,
        n_machines: n_m,
        n_motors: sim.n_motors(),
    };
    let f = std::fs::File::create(args.out.join("summary.json"))
        .context("cannot write summary.json")?;
    serde_json::to_writer_pretty(f, &summary).context("cannot write summary.json")?;
    if let Err(e) = result {
        return Err(Failure::Computation(anyhow!(
            "{e} (outputs up to that time are in {})",
            args.out.display()
        )));
    }
    println!(
        "simulated {:.2} s in {} steps ({:.1} ms wall); min voltage {:.4} pu at bus {} at t = {:.3} s; outputs in {}",
        args.t_end,
        stats.steps,
        wall * 1e3,
        summary.min_voltage_pu,
        summary.min_voltage_bus,
        summary.min_voltage_time_s,
        args.out.display()
    );
    Ok(())
}

/// Writes `voltages.csv`: time, then one column per bus (by number).
pub(crate) fn write_voltages(path: &Path, net: &Network, rec: &Recorder) -> anyhow::Result<()> {
    let n = rec.n_buses();
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
    );
    write!(f, "time")?;
    for b in &net.buses {
        write!(f, ",{}", b.number)?;
    }
    writeln!(f)?;
    for (row, t) in rec.voltages().chunks(n.max(1)).zip(rec.times()) {
        write!(f, "{t:.6}")?;
        for v in row {
            write!(f, ",{v:.6}")?;
        }
        writeln!(f)?;
    }
    f.flush()?;
    Ok(())
}

/// Writes `machines.csv`: time, then speed and angle per machine (by name).
pub(crate) fn write_machines(path: &Path, sim: &Simulator, rec: &Recorder) -> anyhow::Result<()> {
    let width = 2 * rec.n_machines();
    let mut f = std::io::BufWriter::new(
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
    );
    write!(f, "time")?;
    for name in sim.machine_names() {
        write!(f, ",{name}_speed,{name}_angle_deg")?;
    }
    writeln!(f)?;
    for (k, t) in rec.times().iter().enumerate() {
        write!(f, "{t:.6}")?;
        for v in &rec.machines()[k * width..(k + 1) * width] {
            write!(f, ",{v:.8}")?;
        }
        writeln!(f)?;
    }
    f.flush()?;
    Ok(())
}
