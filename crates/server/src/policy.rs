//! `corral-server policy`: exported policies (`corral export --onnx DIR`) in Rust.
//!
//! `policy check DIR` runs the export's recorded observations (`samples.safetensors`)
//! through tract and compares the actions with PyTorch's and onnxruntime's; with
//! `--scenario`, it also checks that the actors can read that scenario's observations.

use std::collections::BTreeMap;
use std::path::PathBuf;

use anyhow::Context as _;
use corral_policy::{samples, Input, KindLayout, OnnxPolicy};
use corral_sim::fields::{FieldData, Role};
use corral_sim::{ObsSpec, RobotKind, ScenarioConfig, StepOutput};

use crate::parse_override;

/// Largest |tract − reference| action difference `policy check` accepts.
pub const TOLERANCE: f32 = 1e-5;

/// Arguments of `policy`.
#[derive(clap::Args, Debug)]
pub struct PolicyArgs {
    #[command(subcommand)]
    pub command: PolicyCommand,
}

/// Subcommands of `policy`.
#[derive(clap::Subcommand, Debug)]
pub enum PolicyCommand {
    /// Load an export with tract, check its actions against the recorded PyTorch and
    /// onnxruntime actions (max |difference| <= 1e-5) and, with --scenario, that it fits
    /// that scenario's observations.
    Check(CheckArgs),
}

/// Arguments of `policy check`.
#[derive(clap::Args, Debug)]
pub struct CheckArgs {
    /// Export folder (`manifest.json`, `<kind>.onnx`, `samples.safetensors`).
    pub dir: PathBuf,
    /// Scenario the policy should drive; its observation layout must match the export's.
    #[arg(long, short = 's')]
    pub scenario: Option<PathBuf>,
    /// Override a scenario value (repeatable; TOML values).
    #[arg(long = "set", value_name = "KEY=VALUE", requires = "scenario")]
    pub overrides: Vec<String>,
}

/// Runs `policy`.
pub fn run(args: &PolicyArgs) -> anyhow::Result<()> {
    match &args.command {
        PolicyCommand::Check(a) => check(a),
    }
}

fn check(args: &CheckArgs) -> anyhow::Result<()> {
    let policy = OnnxPolicy::load(&args.dir)?;
    let m = policy.manifest();
    println!("policy {} (scenario {}, dt {} s, layout {})", args.dir.display(), m.scenario_id, m.dt, m.layout_version);
    if let Some(file) = &args.scenario {
        let overrides = args.overrides.iter().map(|s| parse_override(s)).collect::<anyhow::Result<Vec<_>>>()?;
        let cfg = ScenarioConfig::from_file_with_overrides(file, &overrides)?;
        fits(&policy, &cfg)?;
        println!("fits scenario {} ({})", cfg.id, file.display());
    }
    let mut bad = Vec::new();
    let diffs = samples::max_abs_diff(&policy)
        .with_context(|| format!("{}: comparing with the recorded actions", args.dir.display()))?;
    for (kind, by_reference) in diffs {
        let actor = policy.actor(&kind).expect("checked kind");
        let names: Vec<&str> = actor.inputs().iter().map(|i| i.name.as_str()).collect();
        for reference in ["torch", "onnxruntime"] {
            let d = *by_reference
                .get(reference)
                .with_context(|| format!("{}: no recorded {reference} actions of {kind}", args.dir.display()))?;
            println!("{kind}: inputs {names:?} -> action ({} values); max |tract - {reference}| {d:.2e}", actor.act_dim());
            if !(d <= TOLERANCE) {
                bad.push(format!("{kind} vs {reference}: {d:.2e}"));
            }
        }
    }
    anyhow::ensure!(bad.is_empty(), "tract differs from the recorded actions by more than {TOLERANCE:.0e}: {}", bad.join(", "));
    Ok(())
}

/// The observation layouts of a scenario, as the manifest states them.
pub fn layouts(cfg: &ScenarioConfig) -> anyhow::Result<(String, Vec<String>, BTreeMap<String, KindLayout>)> {
    let spec = ObsSpec::new(cfg);
    let mut out = BTreeMap::new();
    for k in &spec.kinds {
        if k.count == 0 {
            continue;
        }
        let layout: KindLayout = serde_json::from_value(serde_json::to_value(k)?)?;
        out.insert(k.kind.to_string(), layout);
    }
    Ok((spec.version.to_string(), spec.categories.iter().map(|c| c.to_string()).collect(), out))
}

/// Errors with one line when `policy` cannot read the observations of `cfg`.
pub fn fits(policy: &OnnxPolicy, cfg: &ScenarioConfig) -> anyhow::Result<()> {
    let (version, categories, layouts) = layouts(cfg)?;
    policy.check(&cfg.id, &version, &categories, &layouts)?;
    Ok(())
}

/// The actions `f32 (envs · robots, act_dim)` of `kind`'s actor for every robot of that kind
/// in `out` (all envs as one batch), read from the simulator's observation buffers.
pub fn act(policy: &OnnxPolicy, kind: RobotKind, out: &StepOutput) -> anyhow::Result<Vec<f32>> {
    let actor = policy.actor(kind.name()).with_context(|| format!("the policy has no {} actor", kind.name()))?;
    let b = out.kind(kind);
    // The kind's observation buffers, by the field table's roles (nothing listed here).
    let fields = b.fields();
    let inputs: Vec<Input> = actor
        .inputs()
        .iter()
        .map(|s| {
            let f = fields.iter().find(|f| f.role == Role::Obs && f.name == s.name).ok_or_else(|| {
                anyhow::anyhow!("{} actor input {:?} is not an observation buffer", kind.name(), s.name)
            })?;
            match f.data {
                FieldData::U8(d) => Ok(Input::U8(d)),
                FieldData::F32(d) => Ok(Input::F32(d)),
                FieldData::Bool(d) => Ok(Input::Bool(d)),
                FieldData::U32(_) => Err(anyhow::anyhow!("{} observation {:?} is u32, which no actor takes", kind.name(), s.name)),
            }
        })
        .collect::<anyhow::Result<_>>()?;
    let rows = b.alive.len();
    Ok(actor.act(rows, &inputs)?)
}
