//! `corral-server`: serve arenas over zenoh, validate scenarios, benchmark the simulator,
//! record episodes to MCAP.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use corral_server::{bench, record, serve, validate};

/// Corral env server and tools. Without a subcommand it serves `scenarios/paper-sim.toml`
/// with the defaults of `serve`.
#[derive(Parser, Debug)]
#[command(name = "corral-server", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

/// `serve` with every default (what a bare `corral-server` / `cargo run` does).
#[derive(Parser, Debug)]
struct ServeDefaults {
    #[command(flatten)]
    args: serve::ServeArgs,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Serve a batch of arenas over Eclipse Zenoh (loopback only unless configured).
    Serve(serve::ServeArgs),
    /// Check a scenario file and print a one-screen summary (or the error).
    Validate(validate::ValidateArgs),
    /// Step many arenas with seeded random actions and report throughput as JSON or text.
    Bench(bench::BenchArgs),
    /// Record episodes of one env (seeded random or zero actions) to an MCAP file for Foxglove.
    Record(record::RecordArgs),
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("CORRAL_LOG")
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    let result = match cli.command {
        None => serve::run(&ServeDefaults::parse_from(["corral-server"]).args),
        Some(Command::Serve(args)) => serve::run(&args),
        Some(Command::Validate(args)) => validate::run(&args),
        Some(Command::Bench(args)) => bench::run(&args),
        Some(Command::Record(args)) => record::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
