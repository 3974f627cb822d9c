//! `corral-server validate`: a one-screen summary of a scenario.

use std::fmt::Write;

use corral_sim::{RobotKind, ScenarioConfig};

use crate::ScenarioArgs;

/// Arguments of `validate`.
#[derive(clap::Args, Debug)]
pub struct ValidateArgs {
    /// Scenario file to check.
    pub file: std::path::PathBuf,
    /// Override a scenario value, e.g. `--set arena.obstacles.count=5` (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Print the full resolved scenario as TOML instead of the summary.
    #[arg(long, conflicts_with = "spec_json")]
    pub full: bool,
    /// Print the observation/action spec as JSON instead of the summary.
    #[arg(long = "spec-json")]
    pub spec_json: bool,
}

/// Validates and prints the summary.
pub fn run(args: &ValidateArgs) -> anyhow::Result<()> {
    let cfg = ScenarioArgs { scenario: args.file.clone(), overrides: args.overrides.clone() }.load()?;
    if args.full {
        print!("{}", cfg.to_toml_string());
    } else if args.spec_json {
        println!("{}", corral_sim::ObsSpec::new(&cfg).to_json());
    } else {
        print!("{}", summary(&cfg));
    }
    Ok(())
}

/// The one-screen summary.
pub fn summary(cfg: &ScenarioConfig) -> String {
    let a = &cfg.arena;
    let mut s = String::new();
    let _ = writeln!(s, "scenario  {}  ({})", cfg.id, cfg.description);
    let _ = writeln!(
        s,
        "arena     {} m x {} m, walls {} m, dt {} s x {} sub-steps, {} steps max ({} s)",
        a.width,
        a.height,
        a.wall_thickness,
        a.dt,
        a.substeps,
        cfg.episode.max_steps,
        cfg.episode.max_steps as f32 * a.dt
    );
    let o = &a.obstacles;
    let count = match cfg.randomization.obstacle_count {
        Some([lo, hi]) => format!("{lo}..={hi}"),
        None => o.count.to_string(),
    };
    let _ = writeln!(
        s,
        "obstacles {count} static ({:?}, {}..{} m, clearance {} m), {} moving (r {} m at {} m/s)",
        o.shape, o.min_size, o.max_size, o.clearance, a.moving_obstacles.count, a.moving_obstacles.radius,
        a.moving_obstacles.speed
    );
    let _ = writeln!(s, "robots    kind           count  radius  speed    grid");
    for kind in RobotKind::ALL {
        let g = cfg.robots.grid(kind);
        let _ = writeln!(
            s,
            "          {:<14} {:>5}  {:>4} m  {:>4} m/s  {}x{} cells of {} m ({} m{})",
            kind.name(),
            cfg.robots.count(kind),
            cfg.robots.radius(kind),
            cfg.robots.max_speed(kind),
            g.size,
            g.size,
            g.cell,
            g.size as f32 * g.cell,
            if kind.is_ground() { ", heading-up" } else { ", north-up" }
        );
    }
    let e = &cfg.episode;
    let _ = writeln!(
        s,
        "episode   catch radius {} m, caught runners {}, {}",
        e.catch_radius,
        if e.remove_caught_runners { "removed" } else { "stay in play" },
        if e.end_on_success { "ends on equilibrium success" } else { "runs to max steps" }
    );
    let c = &cfg.comms;
    let _ = writeln!(
        s,
        "comms     range C2 {} m, direct {} m, runner positions {:?}, latency {} steps, drop {}/m",
        c.range, c.direct_range, c.runner_positions, c.latency_steps, c.drop_per_metre
    );
    let spec = corral_sim::ObsSpec::new(cfg);
    let _ = writeln!(s, "spec      {}; grid bits: {}", spec.version, spec.categories.join(", "));
    for k in spec.kinds.iter().filter(|k| k.count > 0) {
        let entities: Vec<String> =
            k.entities.iter().map(|e| format!("{} ({} x {})", e.name, e.capacity, e.fields.len())).collect();
        let _ = writeln!(
            s,
            "          {:<14} grid u8 ({n}, {n}), vec f32 ({}), entities {}, action f32 ({}) [{}]",
            k.kind,
            k.vec_fields.len(),
            entities.join(", "),
            k.act_dim,
            k.act_fields.join(", "),
            n = k.grid_size
        );
    }
    let _ = writeln!(s, "          vec fields: {}", corral_sim::obs::VEC_FIELDS.join(", "));
    let _ = writeln!(s, "          global state f32 ({}); reward terms: {}", spec.global_state_dim, spec.reward_terms.join(", "));
    let _ = writeln!(s, "status    ok");
    s
}
