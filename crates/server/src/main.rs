//! `corral-server`: serve arenas over zenoh, validate scenarios, benchmark the simulator,
//! record episodes to MCAP, check exported policies, deploy them to robots (or a stand-in fleet).

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use corral_server::{bench, deploy, fleet, policy, record, serve, validate};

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
    /// Record episodes of one env (seeded random or zero actions, or an exported policy) to an MCAP file for Foxglove.
    Record(record::RecordArgs),
    /// Exported policies (`corral export --onnx DIR`) run with tract: parity checks.
    Policy(policy::PolicyArgs),
    /// Drive robots with an exported policy: poses in, velocity commands out over Zenoh
    /// (JSON, or ROS 2 Twist in CDR with --ros2), with stale-pose, speed and bubble safety.
    Deploy(deploy::DeployArgs),
    /// A stand-in robot fleet for `deploy`: one simulated arena in real time, poses out
    /// (noise, latency), commands in, scripted runners.
    Fleet(fleet::FleetArgs),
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
        Some(Command::Policy(args)) => policy::run(&args),
        Some(Command::Deploy(args)) => deploy::run(&args),
        Some(Command::Fleet(args)) => fleet::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
