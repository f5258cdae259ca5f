//! `fidvr`: the command-line front end. It parses arguments, installs logging and calls the
//! library crates; the work happens there.
//!
//! Exit codes: 0 success; 1 the computation ran but failed (e.g. a power flow did not converge);
//! 2 bad input or usage (unreadable or malformed case, unknown scenario).

mod cluster;
mod episode;
mod evaluate;
mod experiment;
mod plot;
mod powerflow;
mod scenarios;
mod simulate;
mod train;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Learning real-time load shedding against fault-induced delayed voltage recovery.
#[derive(Debug, Parser)]
#[command(name = "fidvr", version, about, long_about = None)]
struct Cli {
    /// Log filter (e.g. `info`, `sim_core=debug`); also read from `RUST_LOG`. Default: `info`
    /// for the services (coordinator, worker), `warn` otherwise.
    #[arg(long, global = true, value_name = "FILTER")]
    log: Option<String>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Solve the power flow of a PSS/E RAW case.
    Powerflow(powerflow::Args),
    /// Run a dynamic simulation (fault, events) and write voltages, machines, summary and plot.
    Simulate(simulate::Args),
    /// List the paper's training or test scenarios.
    Scenarios(scenarios::Args),
    /// Train a load-shedding policy (ARS, guided ES, guided meta ES with or without masks) with a
    /// local coordinator and workers.
    Train(train::Args),
    /// Serve the job and worker APIs: jobs, parameters, leases, checkpoints.
    Coordinator(cluster::CoordinatorArgs),
    /// Run rollouts for a coordinator on this machine's cores.
    Worker(cluster::WorkerArgs),
    /// Submit a job spec to a coordinator; prints the job id on its last line.
    Submit(cluster::SubmitArgs),
    /// Follow a job's progress; exits 0 when it succeeds.
    Watch(cluster::WatchArgs),
    /// List a coordinator's jobs.
    Jobs(cluster::JobsArgs),
    /// Download a job's policy file.
    FetchPolicy(cluster::FetchArgs),
    /// Cancel a job.
    Cancel(cluster::CancelArgs),
    /// Evaluate a job's policy on a scenario set, on the coordinator's workers.
    EvaluateJob(cluster::EvaluateJobArgs),
    /// Run a policy over the paper's training or test scenarios and count the failures.
    Evaluate(evaluate::Args),
    /// Reproduce the paper's comparison: train every method with several seeds, evaluate them
    /// and the baselines on the test scenarios, write report.md with Tables II and III and the
    /// figures.
    Experiment(experiment::Args),
    /// Describe the FIDVR environment: observation and action names, sizes, reward.
    EnvInfo(episode::InfoArgs),
}

/// An error that maps to an exit code.
#[derive(Debug)]
pub enum Failure {
    /// Bad input or usage: exit 2.
    Input(anyhow::Error),
    /// The computation failed: exit 1 (the details were already printed).
    Computation(anyhow::Error),
}

impl From<anyhow::Error> for Failure {
    fn from(e: anyhow::Error) -> Self {
        Failure::Input(e)
    }
}

/// `println!` panics when standard output cannot be written (`fidvr scenarios | head -1`
/// closes the pipe early; `> /dev/full` has no room). That is not a bug of the run: a closed
/// pipe ends the process quietly with status 0, as Unix filters do when their reader has
/// what it wanted, and any other write error is reported as an error (status 1), never as a
/// panic. Every other panic keeps the default report.
fn end_quietly_on_closed_stdout() {
    let default = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let message = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if let Some(why) = message.strip_prefix("failed printing to stdout: ") {
            if why.contains("Broken pipe") {
                std::process::exit(0);
            }
            eprintln!("error: cannot write to standard output: {why}");
            std::process::exit(1);
        }
        default(info);
    }));
}

fn main() -> ExitCode {
    end_quietly_on_closed_stdout();
    let cli = Cli::parse();
    let service = matches!(cli.command, Command::Coordinator(_) | Command::Worker(_));
    let filter = cli
        .log
        .clone()
        .or_else(|| std::env::var("RUST_LOG").ok())
        .unwrap_or_else(|| if service { "info" } else { "warn" }.into());
    // Colour codes only for a terminal: a log file or a pipe gets plain text.
    let ansi = std::io::IsTerminal::is_terminal(&std::io::stderr());
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new(filter))
        .with_writer(std::io::stderr)
        .with_ansi(ansi)
        .init();
    let result = match cli.command {
        Command::Powerflow(args) => powerflow::run(args),
        // With a policy or an environment config, `simulate` runs an environment episode.
        Command::Simulate(args) if args.policy.is_some() || args.env_config.is_some() => {
            episode::run(args)
        }
        Command::Simulate(args) => simulate::run(args),
        Command::Scenarios(args) => scenarios::run(args),
        Command::EnvInfo(args) => episode::info(args),
        Command::Evaluate(args) => evaluate::run(args),
        Command::Experiment(args) => experiment::run(args),
        Command::Train(args) => train::run(args),
        Command::Coordinator(args) => cluster::coordinator(args),
        Command::Worker(args) => cluster::worker(args),
        Command::Submit(args) => cluster::submit(args),
        Command::Watch(args) => cluster::watch(args),
        Command::Jobs(args) => cluster::jobs(args),
        Command::FetchPolicy(args) => cluster::fetch_policy(args),
        Command::Cancel(args) => cluster::cancel(args),
        Command::EvaluateJob(args) => cluster::evaluate_job(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Input(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(2)
        }
        Err(Failure::Computation(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::from(1)
        }
    }
}
