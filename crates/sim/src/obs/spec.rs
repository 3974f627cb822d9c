//! The observation spec: shapes, dtypes and field names of every output, from the scenario.

use corral_sensors::Category;
use serde::Serialize;

use crate::fields::{env_field_specs, kind_field_specs, EnvDims, FieldSpec, KindDims};
use crate::kind::RobotKind;
use crate::metrics::Metric;
use crate::rewards::RewardTerm;
use crate::scenario::ScenarioConfig;

/// Version of the observation/action/reward layout; bumped whenever any of them changes.
pub const LAYOUT_VERSION: &str = "corral/v2";

pub use crate::fields::{
    global_state_dim, runner_capacity, team_capacity, RUNNER_DIM, RUNNER_FIELDS, STATE_DIM, STATE_FIELDS,
    STATE_ROBOT_FIELDS, TEAM_DIM, TEAM_FIELDS, VEC_DIM, VEC_FIELDS,
};

/// Spec of one fixed-capacity entity list.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EntitySpec {
    /// List name (`runners`, `team`).
    pub name: &'static str,
    /// Capacity K (entries beyond the known ones are masked out).
    pub capacity: usize,
    /// Field names (F = their count); the buffer is `f32 (envs, robots, K, F)` plus a
    /// `bool (envs, robots, K)` mask.
    pub fields: Vec<&'static str>,
}

/// Dtype and per-env shape of one output buffer (the batched array is `(envs, *shape)`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BufferSpec {
    /// numpy dtype name (`uint8`, `float32`, `bool`, `uint32`).
    pub dtype: &'static str,
    /// Shape after the env axis.
    pub shape: Vec<usize>,
    /// What the buffer is for (`obs`, `reward`, `done`, `info`; see [`crate::fields::Role`]).
    pub role: &'static str,
}

/// Spec of one robot kind's observations and actions.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct KindSpec {
    /// Kind name.
    pub kind: &'static str,
    /// Team the kind plays for (`catching`, `runner`).
    pub team: &'static str,
    /// PettingZoo agent-name prefix.
    pub agent_prefix: &'static str,
    /// Robots of the kind per env.
    pub count: usize,
    /// Action dimension (actions are `f32` in `[-1, 1]`).
    pub act_dim: usize,
    /// Names of the action components.
    pub act_fields: Vec<&'static str>,
    /// Grid side N; the grid is `u8 (envs, robots, N, N)` with one bit per category.
    pub grid_size: usize,
    /// Grid cell side in m.
    pub grid_cell: f32,
    /// Block side p of the network-form grid `grid_channels`, `u8 (envs, robots, C, ⌈N/p⌉,
    /// ⌈N/p⌉)` (0: not written; `robots.<kind>.grid.pool`).
    pub grid_pool: usize,
    /// Whether the grid is world-aligned (north-up) rather than heading-up.
    pub grid_north_up: bool,
    /// Vector observation fields; the buffer is `f32 (envs, robots, D)`.
    pub vec_fields: Vec<&'static str>,
    /// Entity lists.
    pub entities: Vec<EntitySpec>,
    /// Every output buffer of the kind by name (`grid`, `vec`, `runners`, `runners_mask`,
    /// `team`, `team_mask`, `reward`, `reward_terms`, `alive`, `state`), with dtype and shape.
    pub buffers: std::collections::BTreeMap<&'static str, BufferSpec>,
}

/// Shapes, dtypes and names of everything a batched env produces.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ObsSpec {
    /// Layout version.
    pub version: &'static str,
    /// Scenario id.
    pub scenario: String,
    /// Grid categories in bit order (bit i = `categories[i]`).
    pub categories: Vec<&'static str>,
    /// Per-kind specs, in buffer order (catcher, observer, communication, runner).
    pub kinds: Vec<KindSpec>,
    /// Reward term names, in buffer order.
    pub reward_terms: Vec<&'static str>,
    /// Metric names, in buffer order.
    pub metrics: Vec<&'static str>,
    /// Fields of a robot's true-state row.
    pub state_fields: Vec<&'static str>,
    /// Length of the global state vector (`f32 (envs, S)`): per robot in buffer order the
    /// `STATE_ROBOT_FIELDS`, then `time`.
    pub global_state_dim: usize,
    /// Fields of one robot's row of the global state (`STATE_ROBOT_FIELDS`).
    pub state_robot_fields: Vec<&'static str>,
    /// Team names in team-reward order.
    pub teams: Vec<&'static str>,
    /// Every per-env output buffer by name (`team_reward`, `terminated`, `truncated`,
    /// `episode_step`, `reset`, `episode_done`, `metrics`, `global_state`), with dtype and shape.
    pub buffers: std::collections::BTreeMap<&'static str, BufferSpec>,
}

/// The spec's `buffers` map of table fields (name to dtype and per-env shape).
fn buffer_specs(fields: Vec<FieldSpec>) -> std::collections::BTreeMap<&'static str, BufferSpec> {
    fields.into_iter().map(|f| (f.name, BufferSpec { dtype: f.dtype.numpy(), shape: f.shape, role: f.role.name() })).collect()
}

impl ObsSpec {
    /// The spec of a scenario.
    pub fn new(cfg: &ScenarioConfig) -> Self {
        let kinds = RobotKind::ALL
            .into_iter()
            .map(|kind| {
                let g = cfg.robots.grid(kind);
                let mut entities =
                    vec![EntitySpec { name: "runners", capacity: runner_capacity(cfg), fields: RUNNER_FIELDS.to_vec() }];
                if kind == RobotKind::Communication {
                    entities.push(EntitySpec {
                        name: "team",
                        capacity: team_capacity(cfg, kind),
                        fields: TEAM_FIELDS.to_vec(),
                    });
                }
                let buffers = buffer_specs(kind_field_specs(kind, &KindDims::new(cfg, kind)));
                KindSpec {
                    kind: kind.name(),
                    team: kind.team().name(),
                    agent_prefix: kind.agent_prefix(),
                    count: cfg.robots.count(kind),
                    act_dim: kind.act_dim(),
                    act_fields: if kind.is_ground() { vec!["v", "omega"] } else { vec!["vx", "vy", "vz"] },
                    grid_size: g.size as usize,
                    grid_cell: g.cell,
                    grid_pool: g.pool as usize,
                    grid_north_up: !kind.is_ground(),
                    vec_fields: VEC_FIELDS.to_vec(),
                    entities,
                    buffers,
                }
            })
            .collect();
        Self {
            version: LAYOUT_VERSION,
            scenario: cfg.id.clone(),
            categories: Category::ALL.iter().map(|c| c.name()).collect(),
            kinds,
            reward_terms: RewardTerm::ALL.iter().map(|t| t.name()).collect(),
            metrics: Metric::ALL.iter().map(|m| m.name()).collect(),
            state_fields: STATE_FIELDS.to_vec(),
            global_state_dim: global_state_dim(cfg),
            state_robot_fields: STATE_ROBOT_FIELDS.to_vec(),
            teams: crate::kind::Team::ALL.iter().map(|t| t.name()).collect(),
            buffers: buffer_specs(env_field_specs(&EnvDims::new(cfg))),
        }
    }

    /// Grid category names in bit order.
    pub fn categories_in_bit_order() -> Vec<&'static str> {
        Category::ALL.iter().map(|c| c.name()).collect()
    }

    /// The spec as pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default()
    }
}
