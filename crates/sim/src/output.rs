//! Batched step outputs: per-kind buffers shaped `(envs, robots, …)`, allocated once.

use crate::arena::Arena;
use crate::kind::{RobotKind, Team};
use crate::metrics::Metric;
use crate::obs::{self, ObsRows};
use crate::rewards::RewardTerm;
use crate::scenario::ScenarioConfig;

pub use crate::obs::{STATE_DIM, STATE_FIELDS};

/// Outputs of one robot kind for every env.
#[derive(Clone, Debug)]
pub struct KindBuffers {
    /// The kind.
    pub kind: RobotKind,
    /// Robots of the kind per env.
    pub robots: usize,
    /// True state, `f32 (envs, robots, STATE_DIM)`.
    pub state: Vec<f32>,
    /// Reward this step, `f32 (envs, robots)`.
    pub reward: Vec<f32>,
    /// Reward terms this step, `f32 (envs, robots, RewardTerm::COUNT)`.
    pub reward_terms: Vec<f32>,
    /// Whether each robot is in play, `bool (envs, robots)`.
    pub alive: Vec<bool>,
    /// Grid side N of the kind.
    pub grid_size: usize,
    /// Grid sensor bit masks, `u8 (envs, robots, N, N)`.
    pub grid: Vec<u8>,
    /// Vector observation, `f32 (envs, robots, VEC_DIM)`.
    pub vec: Vec<f32>,
    /// Capacity of the runner list.
    pub runner_cap: usize,
    /// Known runners, `f32 (envs, robots, K, RUNNER_DIM)`.
    pub runners: Vec<f32>,
    /// Valid runner entries, `bool (envs, robots, K)`.
    pub runners_mask: Vec<bool>,
    /// Capacity of the team list (0 but for communication robots).
    pub team_cap: usize,
    /// Teammates, `f32 (envs, robots, K_team, TEAM_DIM)`.
    pub team: Vec<f32>,
    /// Valid team entries, `bool (envs, robots, K_team)`.
    pub team_mask: Vec<bool>,
}

/// Everything one batched step produces.
#[derive(Clone, Debug)]
pub struct StepOutput {
    /// Number of envs.
    pub envs: usize,
    /// Per-kind outputs, indexed by `RobotKind as usize`.
    pub kinds: [KindBuffers; RobotKind::COUNT],
    /// Group reward per team this step, `f32 (envs, 2)` (catching, runner).
    pub team_reward: Vec<f32>,
    /// Episode ended by a terminal event, `bool (envs)`.
    pub terminated: Vec<bool>,
    /// Episode cut at `episode.max_steps`, `bool (envs)`.
    pub truncated: Vec<bool>,
    /// Steps since the env's reset, `u32 (envs)`.
    pub episode_step: Vec<u32>,
    /// The env was reset by this call (reset, or next-step auto-reset), `bool (envs)`.
    pub reset: Vec<bool>,
    /// An episode finished in this call and its metrics are in `metrics`, `bool (envs)`.
    pub episode_done: Vec<bool>,
    /// Metrics of the episode that finished, `f32 (envs, Metric::COUNT)`; NaN elsewhere.
    pub metrics: Vec<f32>,
    /// Length S of the global state.
    pub state_dim: usize,
    /// Global state for centralised critics, `f32 (envs, S)` (see [`crate::obs::ObsSpec`]).
    pub global_state: Vec<f32>,
}

impl StepOutput {
    /// Buffers for `envs` arenas of `cfg`.
    pub fn new(cfg: &ScenarioConfig, envs: usize) -> Self {
        let kinds = RobotKind::ALL.map(|kind| {
            let n = cfg.robots.count(kind);
            let g = cfg.robots.grid(kind).size as usize;
            let (rk, tk) = (obs::runner_capacity(cfg), obs::team_capacity(cfg, kind));
            KindBuffers {
                kind,
                robots: n,
                state: vec![0.0; envs * n * STATE_DIM],
                reward: vec![0.0; envs * n],
                reward_terms: vec![0.0; envs * n * RewardTerm::COUNT],
                alive: vec![false; envs * n],
                grid_size: g,
                grid: vec![0; envs * n * g * g],
                vec: vec![0.0; envs * n * obs::VEC_DIM],
                runner_cap: rk,
                runners: vec![0.0; envs * n * rk * obs::RUNNER_DIM],
                runners_mask: vec![false; envs * n * rk],
                team_cap: tk,
                team: vec![0.0; envs * n * tk * obs::TEAM_DIM],
                team_mask: vec![false; envs * n * tk],
            }
        });
        Self {
            envs,
            kinds,
            team_reward: vec![0.0; envs * 2],
            terminated: vec![false; envs],
            truncated: vec![false; envs],
            episode_step: vec![0; envs],
            reset: vec![false; envs],
            episode_done: vec![false; envs],
            metrics: vec![f32::NAN; envs * Metric::COUNT],
            state_dim: obs::global_state_dim(cfg),
            global_state: vec![0.0; envs * obs::global_state_dim(cfg)],
        }
    }

    /// Bytes of the buffers [`StepOutput::new`] allocates for `envs` arenas of `cfg`
    /// (`None` when the figure overflows `u64`).
    pub fn bytes_for(cfg: &ScenarioConfig, envs: usize) -> Option<u64> {
        const F: u64 = size_of::<f32>() as u64;
        let mut per_env: u64 = 0;
        for kind in RobotKind::ALL {
            let n = cfg.robots.count(kind) as u64;
            let g = u64::from(cfg.robots.grid(kind).size);
            let (rk, tk) = (obs::runner_capacity(cfg) as u64, obs::team_capacity(cfg, kind) as u64);
            let per_robot = (STATE_DIM as u64 + 1 + RewardTerm::COUNT as u64 + obs::VEC_DIM as u64) * F
                + 1 // alive
                + g.checked_mul(g)?
                + rk * (obs::RUNNER_DIM as u64 * F + 1)
                + tk * (obs::TEAM_DIM as u64 * F + 1);
            per_env = per_env.checked_add(n.checked_mul(per_robot)?)?;
        }
        // team_reward, terminated, truncated, episode_step, reset, episode_done, metrics, global state
        per_env += 2 * F + 1 + 1 + 4 + 1 + 1 + Metric::COUNT as u64 * F + obs::global_state_dim(cfg) as u64 * F;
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
        arena.observe(&mut out.obs);
    }

    /// Raw views for writing envs in parallel.
    pub(crate) fn raw(&mut self) -> RawOutput {
        RawOutput {
            kinds: self.kinds.each_mut().map(|k| RawKind {
                state: Raw::new(&mut k.state, k.robots * STATE_DIM),
                reward: Raw::new(&mut k.reward, k.robots),
                terms: Raw::new(&mut k.reward_terms, k.robots * RewardTerm::COUNT),
                alive: Raw::new(&mut k.alive, k.robots),
                grid: Raw::new(&mut k.grid, k.robots * k.grid_size * k.grid_size),
                vec: Raw::new(&mut k.vec, k.robots * obs::VEC_DIM),
                runners: Raw::new(&mut k.runners, k.robots * k.runner_cap * obs::RUNNER_DIM),
                runners_mask: Raw::new(&mut k.runners_mask, k.robots * k.runner_cap),
                team: Raw::new(&mut k.team, k.robots * k.team_cap * obs::TEAM_DIM),
                team_mask: Raw::new(&mut k.team_mask, k.robots * k.team_cap),
            }),
            global_state: Raw::new(&mut self.global_state, self.state_dim),
            team_reward: Raw::new(&mut self.team_reward, 2),
            terminated: Raw::new(&mut self.terminated, 1),
            truncated: Raw::new(&mut self.truncated, 1),
            episode_step: Raw::new(&mut self.episode_step, 1),
            reset: Raw::new(&mut self.reset, 1),
            episode_done: Raw::new(&mut self.episode_done, 1),
            metrics: Raw::new(&mut self.metrics, Metric::COUNT),
        }
    }
}

/// A buffer split into equal per-env rows, shareable across rayon workers.
pub(crate) struct Raw<T> {
    ptr: *mut T,
    row: usize,
    len: usize,
}

impl<T> Clone for Raw<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Raw<T> {}

// SAFETY: a `Raw` only hands out disjoint rows (see `Raw::row`), each to one worker.
unsafe impl<T: Send> Send for Raw<T> {}
// SAFETY: as above; shared access never aliases a row.
unsafe impl<T: Send> Sync for Raw<T> {}

impl<T> Raw<T> {
    fn new(buf: &mut [T], row: usize) -> Self {
        Self { ptr: buf.as_mut_ptr(), row, len: buf.len() }
    }

    /// Row `e` of the buffer.
    ///
    /// # Safety
    /// The buffer must outlive `'a`, and no two live borrows may use the same `e`.
    pub(crate) unsafe fn row<'a>(self, e: usize) -> &'a mut [T] {
        assert!((e + 1) * self.row <= self.len, "env row out of range");
        if self.row == 0 {
            return &mut [];
        }
        // SAFETY: in bounds (checked above); disjointness is the caller's contract.
        unsafe { std::slice::from_raw_parts_mut(self.ptr.add(e * self.row), self.row) }
    }
}

#[derive(Clone, Copy)]
pub(crate) struct RawKind {
    state: Raw<f32>,
    reward: Raw<f32>,
    terms: Raw<f32>,
    alive: Raw<bool>,
    grid: Raw<u8>,
    vec: Raw<f32>,
    runners: Raw<f32>,
    runners_mask: Raw<bool>,
    team: Raw<f32>,
    team_mask: Raw<bool>,
}

/// Raw per-env views of a [`StepOutput`].
#[derive(Clone, Copy)]
pub(crate) struct RawOutput {
    kinds: [RawKind; RobotKind::COUNT],
    team_reward: Raw<f32>,
    terminated: Raw<bool>,
    truncated: Raw<bool>,
    episode_step: Raw<u32>,
    reset: Raw<bool>,
    episode_done: Raw<bool>,
    metrics: Raw<f32>,
    global_state: Raw<f32>,
}

/// Mutable views of one env's rows.
pub(crate) struct EnvOutput<'a> {
    pub(crate) state: [&'a mut [f32]; RobotKind::COUNT],
    pub(crate) reward: [&'a mut [f32]; RobotKind::COUNT],
    pub(crate) terms: [&'a mut [f32]; RobotKind::COUNT],
    pub(crate) alive: [&'a mut [bool]; RobotKind::COUNT],
    pub(crate) team_reward: &'a mut [f32],
    pub(crate) terminated: &'a mut bool,
    pub(crate) truncated: &'a mut bool,
    pub(crate) episode_step: &'a mut u32,
    pub(crate) reset: &'a mut bool,
    pub(crate) episode_done: &'a mut bool,
    pub(crate) metrics: &'a mut [f32],
    pub(crate) obs: ObsRows<'a>,
}

impl RawOutput {
    /// The rows of env `e`.
    ///
    /// # Safety
    /// The [`StepOutput`] must outlive `'a` and not be touched otherwise meanwhile, and no
    /// two live views may share an `e`.
    pub(crate) unsafe fn env<'a>(&self, e: usize) -> EnvOutput<'a> {
        // SAFETY: forwarded contract of `Raw::row`.
        unsafe {
            EnvOutput {
                state: self.kinds.map(|k| k.state.row(e)),
                reward: self.kinds.map(|k| k.reward.row(e)),
                terms: self.kinds.map(|k| k.terms.row(e)),
                alive: self.kinds.map(|k| k.alive.row(e)),
                team_reward: self.team_reward.row(e),
                terminated: &mut self.terminated.row(e)[0],
                truncated: &mut self.truncated.row(e)[0],
                episode_step: &mut self.episode_step.row(e)[0],
                reset: &mut self.reset.row(e)[0],
                episode_done: &mut self.episode_done.row(e)[0],
                metrics: self.metrics.row(e),
                obs: ObsRows {
                    grid: self.kinds.map(|k| k.grid.row(e)),
                    vec: self.kinds.map(|k| k.vec.row(e)),
                    runners: self.kinds.map(|k| k.runners.row(e)),
                    runners_mask: self.kinds.map(|k| k.runners_mask.row(e)),
                    team: self.kinds.map(|k| k.team.row(e)),
                    team_mask: self.kinds.map(|k| k.team_mask.row(e)),
                    state: self.global_state.row(e),
                },
            }
        }
    }
}

impl EnvOutput<'_> {
    /// Writes the arena's current state, rewards and flags (`zero_rewards` after a reset).
    pub(crate) fn write_step(&mut self, arena: &Arena, zero_rewards: bool) {
        let robots = arena.robots();
        for kind in RobotKind::ALL {
            let k = kind as usize;
            for (i, id) in robots.ids(kind).enumerate() {
                let r = &robots[id];
                self.state[k][i * STATE_DIM..(i + 1) * STATE_DIM]
                    .copy_from_slice(&[r.pos[0], r.pos[1], r.z, r.theta, r.vel[0], r.vel[1], r.vel[2]]);
                self.alive[k][i] = r.alive;
                let terms = &mut self.terms[k][i * RewardTerm::COUNT..(i + 1) * RewardTerm::COUNT];
                if zero_rewards {
                    terms.fill(0.0);
                    self.reward[k][i] = 0.0;
                } else {
                    terms.copy_from_slice(arena.rewards().terms(id));
                    self.reward[k][i] = arena.reward(id);
                }
            }
        }
        for team in Team::ALL {
            self.team_reward[team as usize] =
                if zero_rewards { 0.0 } else { arena.rewards().team(team) };
        }
        *self.terminated = !zero_rewards && arena.terminated();
        *self.truncated = !zero_rewards && arena.truncated();
        *self.episode_step = arena.step_count();
    }
}
