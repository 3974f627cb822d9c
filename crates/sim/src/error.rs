//! Errors of the simulator: bad actions, bad masks, impossible layouts.

use crate::kind::RobotKind;
use crate::scenario::ScenarioError;

/// Everything that can go wrong while building or stepping arenas.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    /// The scenario is invalid.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// An action buffer has the wrong length.
    #[error("actions for `{kind}`: expected {expected} values ({envs} envs × {robots} robots × {act_dim}), got {got}")]
    ActionShape {
        /// Robot kind.
        kind: RobotKind,
        /// Expected number of values.
        expected: usize,
        /// Envs in the batch.
        envs: usize,
        /// Robots of the kind per env.
        robots: usize,
        /// Action dimension of the kind.
        act_dim: usize,
        /// Number of values received.
        got: usize,
    },
    /// An action is NaN or infinite.
    #[error("actions for `{kind}`: non-finite value {value} at env {env}, robot {robot}, component {component}")]
    NonFiniteAction {
        /// Robot kind.
        kind: RobotKind,
        /// Env index.
        env: usize,
        /// Robot index within the kind.
        robot: usize,
        /// Action component.
        component: usize,
        /// The offending value.
        value: f32,
    },
    /// A reset mask has the wrong length.
    #[error("reset mask: expected {expected} entries (one per env), got {got}")]
    MaskLength {
        /// Number of envs.
        expected: usize,
        /// Entries received.
        got: usize,
    },
    /// Random placement failed to find room.
    #[error("env {env}: could not place {what} without overlap after {attempts} attempts; lower the counts or enlarge the arena")]
    Placement {
        /// Env index.
        env: usize,
        /// What could not be placed.
        what: String,
        /// Attempts made.
        attempts: u32,
    },
    /// A hand-built layout does not match the scenario.
    #[error("layout: {0}")]
    Layout(String),
    /// A batch that does not fit in memory (checked before allocating).
    #[error("{}", too_large_message(*.envs, *.needed, *.outputs, *.available))]
    TooLarge {
        /// Envs asked for.
        envs: usize,
        /// Bytes the batch needs (`None`: more than `u64` holds).
        needed: Option<u64>,
        /// Bytes of one batch of output buffers (`None`: more than `u64` holds).
        outputs: Option<u64>,
        /// Bytes the OS reports available (`None`: unknown).
        available: Option<u64>,
    },
    /// Invalid construction argument.
    #[error("{0}")]
    Invalid(String),
}

fn too_large_message(envs: usize, needed: Option<u64>, outputs: Option<u64>, available: Option<u64>) -> String {
    use crate::units::human_bytes;
    let outputs = outputs.map_or("more than 18.4 EB".to_string(), human_bytes);
    let needed = needed.map_or("more than 18.4 EB".to_string(), human_bytes);
    let available = available.map_or("the 1.1 TB limit used when the OS does not say".to_string(), |a| {
        format!("{} available", human_bytes(a))
    });
    format!("num_envs={envs} needs {outputs} of output buffers ({needed} in all with the arenas); this machine has {available}: use fewer envs, robots or smaller grids")
}
