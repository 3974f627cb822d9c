//! `corral-server`: validate scenarios and benchmark the simulator from the command line.

mod bench;
mod validate;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Corral env server and tools.
#[derive(Parser, Debug)]
#[command(name = "corral-server", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Check a scenario file and print a one-screen summary (or the error).
    Validate(validate::ValidateArgs),
    /// Step many arenas with seeded random actions and report throughput as JSON or text.
    Bench(bench::BenchArgs),
}

/// Scenario selection shared by the subcommands.
#[derive(clap::Args, Debug, Clone)]
pub struct ScenarioArgs {
    /// Scenario file (`scenarios/*.toml`).
    #[arg(long, short = 's', default_value = "scenarios/paper-sim.toml")]
    pub scenario: PathBuf,
    /// Override a scenario value, e.g. `--set arena.obstacles.count=5` (repeatable; TOML values).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
}

impl ScenarioArgs {
    /// Loads the scenario with its overrides.
    pub fn load(&self) -> anyhow::Result<corral_sim::ScenarioConfig> {
        let overrides = self
            .overrides
            .iter()
            .map(|s| parse_override(s))
            .collect::<anyhow::Result<Vec<_>>>()?;
        Ok(corral_sim::ScenarioConfig::from_file_with_overrides(&self.scenario, &overrides)?)
    }
}

/// Parses `key=value` where value is a TOML value (bare words are taken as strings).
fn parse_override(s: &str) -> anyhow::Result<(String, toml::Value)> {
    let (key, value) = s
        .split_once('=')
        .ok_or_else(|| anyhow::anyhow!("override `{s}` must look like KEY=VALUE"))?;
    let doc = format!("v = {value}");
    let value = match doc.parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(value.to_string())),
        Err(_) => toml::Value::String(value.trim().to_string()),
    };
    Ok((key.trim().to_string(), value))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Validate(args) => validate::run(&args),
        Command::Bench(args) => bench::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
