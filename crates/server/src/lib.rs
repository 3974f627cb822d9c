//! The Corral env server: zenoh serving, wire format, and the CLI's subcommands.

pub mod bench;
pub mod deploy;
pub mod fleet;
pub mod lease;
pub mod net;
mod outputs;
pub mod policy;
pub mod record;
pub mod robots;
mod request;
pub mod serve;
pub mod slots;
pub mod validate;
pub mod wire;

use std::path::PathBuf;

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
        let overrides = self.overrides.iter().map(|s| parse_override(s)).collect::<anyhow::Result<Vec<_>>>()?;
        Ok(corral_sim::ScenarioConfig::from_file_with_overrides(&self.scenario, &overrides)?)
    }
}

/// Parses `key=value` where value is a TOML value (bare words are taken as strings).
pub fn parse_override(s: &str) -> anyhow::Result<(String, toml::Value)> {
    let (key, value) =
        s.split_once('=').ok_or_else(|| anyhow::anyhow!("override `{s}` must look like KEY=VALUE"))?;
    let doc = format!("v = {value}");
    let value = match doc.parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").unwrap_or(toml::Value::String(value.to_string())),
        Err(_) => toml::Value::String(value.trim().to_string()),
    };
    Ok((key.trim().to_string(), value))
}
