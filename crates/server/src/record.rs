//! `corral-server record`: run episodes of one env with seeded random (or zero) actions, or
//! an exported policy's (`--policy`), and write them to an MCAP file (see
//! [`corral_record`], on the Foxglove SDK) for Foxglove or Lichtblick.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use anyhow::Context as _;
use corral_record::{EpisodeRecorder, GridSelection, RecorderOptions};
use corral_sim::{RobotKind, VecArena, VecArenaOptions};
use rand::{RngExt, SeedableRng};

use crate::ScenarioArgs;

/// Arguments of `record`.
#[derive(clap::Args, Debug)]
#[command(after_help = "The file opens in Foxglove or Lichtblick (3D panel: /corral/v1/scene, \
/corral/v1/tf, /corral/v1/grid/<agent>; Raw Messages or Plot: /corral/v1/step) and with the Python \
`mcap` package (protobuf messages, schemas in the file). `corral replay FILE` draws it. \
Ctrl-C or SIGTERM stops early and still finishes the file.")]
pub struct RecordArgs {
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Output MCAP file (created or truncated).
    #[arg(long, short = 'o')]
    pub out: PathBuf,
    /// Episodes to record (of the recorded env).
    #[arg(long, default_value_t = 1)]
    pub episodes: u64,
    /// Index of the recorded env: it plays exactly the episodes env K of a `VecArena` with
    /// the same seed plays (episodes depend on seed, env index and episode count only).
    #[arg(long = "env", value_name = "K", default_value_t = 0)]
    pub env: usize,
    /// Seed of the arena and of the random actions.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Actions: uniform in [-1, 1] from the seed (`random`) or all zero (`zero`).
    #[arg(long, value_enum, default_value_t = Actions::Random)]
    pub actions: Actions,
    /// Export folder of `corral export --onnx`: its actors drive their kinds (the other
    /// kinds take `--actions`).
    #[arg(long)]
    pub policy: Option<PathBuf>,
    /// Robots whose grid observations are written.
    #[arg(long, value_enum, default_value_t = Grids::All)]
    pub grids: Grids,
}

/// Action source of `record`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Actions {
    /// Seeded uniform actions in [-1, 1].
    Random,
    /// Every action zero (robots stand still, observers hover).
    Zero,
}

/// Grid selection of `record`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Grids {
    /// Every robot's grid.
    All,
    /// Robot 0 of each kind.
    OnePerKind,
    /// No grids.
    None,
}

/// Records the episodes and prints a one-line summary.
pub fn run(args: &RecordArgs) -> anyhow::Result<()> {
    let cfg = args.scenario.load()?;
    anyhow::ensure!(args.episodes >= 1, "--episodes must be >= 1");
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst)).context("installing the Ctrl-C handler")?;

    let policy = match &args.policy {
        Some(dir) => {
            let p = corral_policy::OnnxPolicy::load(dir)?;
            crate::policy::fits(&p, &cfg)?;
            Some(p)
        }
        None => None,
    };
    let driven: Vec<RobotKind> = RobotKind::ALL
        .into_iter()
        .filter(|k| cfg.robots.count(*k) > 0 && policy.as_ref().is_some_and(|p| p.actor(k.name()).is_some()))
        .collect();
    let envs = args.env + 1;
    let mut v = VecArena::new(cfg.clone(), envs, args.seed, VecArenaOptions { threads: Some(1), ..Default::default() })?;
    let grids = match args.grids {
        Grids::All => GridSelection::All,
        Grids::OnePerKind => GridSelection::FirstOfEachKind,
        Grids::None => GridSelection::None,
    };
    let mut rec = EpisodeRecorder::create(&args.out, &cfg, RecorderOptions { grids, ..Default::default() })
        .context("cannot create the recording")?;
    let started = std::time::Instant::now();
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(args.seed ^ 0x004E_C04D);
    let mut actions = RobotKind::ALL.map(|k| vec![0.0f32; envs * cfg.robots.count(k) * k.act_dim()]);
    rec.record_env(&v, args.env)?;
    let mut done = 0;
    while done < args.episodes && !stop.load(Ordering::SeqCst) {
        if args.actions == Actions::Random {
            for a in actions.iter_mut().flatten() {
                *a = rng.random_range(-1.0..1.0);
            }
        }
        if let Some(p) = &policy {
            for &kind in &driven {
                actions[kind as usize] = crate::policy::act(p, kind, v.output())?;
            }
        }
        v.step(actions.each_ref().map(|a| a.as_slice()))?;
        rec.record_env(&v, args.env)?;
        done += u64::from(v.output().episode_done[args.env]);
    }
    let s = rec.finish()?;
    println!(
        "{}: {} messages, {} episodes ({} complete), {} steps, {} bytes, {:.2} s{}",
        args.out.display(),
        s.messages,
        s.episodes,
        done,
        s.frames,
        s.bytes,
        started.elapsed().as_secs_f64(),
        if stop.load(Ordering::SeqCst) { " (interrupted)" } else { "" }
    );
    Ok(())
}
