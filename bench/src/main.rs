//! The `bench` command: thin wiring over the library crates.

use clap::{CommandFactory, FromArgMatches, Parser, Subcommand};

/// `println!` that does not panic when stdout is closed (`bench run ... | head`): the command
/// goes on and writes its files; what the reader no longer takes is dropped.
macro_rules! outln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}

/// `print!` that does not panic when stdout is closed (see `outln!`).
macro_rules! out {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = write!(std::io::stdout(), $($arg)*);
    }};
}

/// `eprintln!` that does not panic when stderr is closed: a log collector that goes away must
/// not cost a run its results.
macro_rules! errln {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stderr(), $($arg)*);
    }};
}

mod error_text;
mod log;
mod perf;
mod publish;
mod report;
mod rt_args;
mod run;
mod run_rt;
mod serve;
mod sweep;
mod telemetry_demo;
mod validate;

#[derive(Parser)]
#[command(
    name = "bench",
    version,
    about = "Hardware-in-the-loop bench for the hybrid minibus"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the paper's design checks (top speed, 0-60 km/h, gradeability, NEDC fuel).
    Validate(validate::Args),
    /// Measure the executive: lockstep NEDC speed and real-time timing statistics.
    Perf(perf::Args),
    /// Design by simulation: the design checks for every combination of a sweep file.
    Sweep(sweep::Args),
    /// Run scenario files (lockstep, in parallel): checks, result.json, junit.xml, telemetry.
    Run(run::Args),
    /// Rebuild report.html of a run folder from its result.json and telemetry.csv.
    Report(report::Args),
    /// Serve the HTTP/JSON control API (docs/api.md): scenarios, runs, results.
    Serve(serve::Args),
    /// Subscribe to the telemetry services and write a CSV, candump or MDF4 file.
    Log(log::Args),
    /// Publish telemetry from the direct loop on the NEDC (for testing the loggers).
    #[command(hide = true)]
    TelemetryDemo(telemetry_demo::Args),
}

fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        // Colour only on a terminal (not in CI logs or files), and no panic when stderr is
        // closed: the subscriber's own report of a failed write would `errln!` and panic.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .log_internal_errors(false)
        .init();
    // The matches as well as the arguments: which flags were typed, not only their values (a
    // real-time flag in a lockstep `bench run` is refused, even when it gives the default).
    let matches = Cli::command().get_matches();
    let cli = Cli::from_arg_matches(&matches).unwrap_or_else(|e| e.exit());
    let result = match cli.command {
        Command::Validate(args) => validate::run(args),
        Command::Perf(args) => perf::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Run(args) => {
            let typed = matches
                .subcommand_matches("run")
                .map(rt_args::realtime_flags_given)
                .unwrap_or_default();
            run::run(args, &typed)
        }
        Command::Report(args) => report::run(args),
        Command::Serve(args) => serve::run(args),
        Command::Log(args) => log::run(args),
        Command::TelemetryDemo(args) => telemetry_demo::run(args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            errln!("error: {}", error_text::error_text(err.as_ref()));
            std::process::ExitCode::from(2)
        }
    }
}
