//! Batched step outputs: per-kind buffers shaped `(envs, robots, …)`, allocated once.
//!
//! The buffers and their names, dtypes and shapes come from the field table in
//! [`crate::fields`]; this module fills them from an arena.

use crate::arena::Arena;
use crate::fields::{field_specs, EnvRows};
use crate::kind::{RobotKind, Team};
use crate::rewards::RewardTerm;
use crate::scenario::ScenarioConfig;

pub use crate::fields::{Dtype, Field, FieldData, FieldSpec, KindBuffers, KindDims, StepOutput, STATE_DIM, STATE_FIELDS};

impl StepOutput {
    /// Bytes of the buffers [`StepOutput::new`] allocates for `envs` arenas of `cfg`
    /// (`None` when the figure overflows `u64`).
    pub fn bytes_for(cfg: &ScenarioConfig, envs: usize) -> Option<u64> {
        let mut per_env: u64 = 0;
        for f in field_specs(cfg) {
            let mut n = f.dtype.size() as u64;
            for &d in &f.shape {
                n = n.checked_mul(d as u64)?;
            }
            per_env = per_env.checked_add(n)?;
        }
        per_env.checked_mul(envs as u64)
    }

    /// Outputs of one kind.
    pub fn kind(&self, kind: RobotKind) -> &KindBuffers {
        &self.kinds[kind as usize]
    }

    /// Writes env `e`'s rows from `arena`: state, rewards, flags and observations
    /// (what [`crate::VecArena`] does after each step; for hand-built scenes and tools).
    pub fn write_env(&mut self, e: usize, arena: &mut Arena) {
        assert!(e < self.envs, "env {e} out of range for {} envs", self.envs);
        let raw = self.raw();
        // SAFETY: `self` is borrowed mutably for the whole call and only row `e` is viewed.
        let mut out = unsafe { raw.env(e) };
        out.write_step(arena, false);
        arena.observe(&mut out);
    }
}

impl EnvRows<'_> {
    /// Writes the arena's current state, rewards and flags (`zero_rewards` after a reset).
    pub(crate) fn write_step(&mut self, arena: &Arena, zero_rewards: bool) {
        let robots = arena.robots();
        for kind in RobotKind::ALL {
            let rows = &mut self.kinds[kind as usize];
            for (i, id) in robots.ids(kind).enumerate() {
                let r = &robots[id];
                rows.state[i * STATE_DIM..(i + 1) * STATE_DIM]
                    .copy_from_slice(&[r.pos[0], r.pos[1], r.z, r.theta, r.vel[0], r.vel[1], r.vel[2]]);
                rows.alive[i] = r.alive;
                let terms = &mut rows.reward_terms[i * RewardTerm::COUNT..(i + 1) * RewardTerm::COUNT];
                if zero_rewards {
                    terms.fill(0.0);
                    rows.reward[i] = 0.0;
                } else {
                    terms.copy_from_slice(arena.rewards().terms(id));
                    rows.reward[i] = arena.reward(id);
                }
            }
        }
        for team in Team::ALL {
            self.team_reward[team as usize] = if zero_rewards { 0.0 } else { arena.rewards().team(team) };
        }
        self.terminated[0] = !zero_rewards && arena.terminated();
        self.truncated[0] = !zero_rewards && arena.truncated();
        self.episode_step[0] = arena.step_count();
    }
}
