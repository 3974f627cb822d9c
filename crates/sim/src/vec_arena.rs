//! `VecArena`: many arenas stepped in parallel with rayon into batched buffers.

use std::sync::Arc;

use rayon::prelude::*;

use crate::arena::Arena;
use crate::error::SimError;
use crate::kind::RobotKind;
use crate::fields::EnvRows;
use crate::output::StepOutput;
use crate::rng::episode_rngs;
use crate::scenario::ScenarioConfig;

/// What happens when an env's episode ends.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AutoReset {
    /// Finished envs keep their final state until [`VecArena::reset`] is called for them.
    Disabled,
    /// Gymnasium's `NEXT_STEP`: the step that ends an episode returns its final state and
    /// metrics; the next `step` call resets that env (ignoring its actions) and returns the
    /// first state of the new episode with zero rewards and `reset = true`.
    #[default]
    NextStep,
}

/// Construction options of a [`VecArena`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct VecArenaOptions {
    /// Worker threads (`None`: one per core).
    pub threads: Option<usize>,
    /// Auto-reset mode (default next-step).
    pub autoreset: AutoReset,
    /// Skip the observations (grids, vectors, entity lists, global state) to time the
    /// physics alone; the observation buffers then stay zero (default false).
    pub skip_observations: bool,
    /// Index of the first env in the seed's streams (default 0): env `e` plays the
    /// episodes of env `first_env + e` of a `VecArena` of the same seed, so one episode of
    /// a large batch can be replayed alone (a per-seed study, a re-run of one row).
    pub first_env: u64,
}

struct Slot {
    arena: Arena,
    /// Episodes started so far in this env (the next episode's index).
    episodes: u64,
    needs_reset: bool,
}

/// `n` arenas of one scenario, stepped in parallel, writing into buffers allocated once.
pub struct VecArena {
    cfg: Arc<ScenarioConfig>,
    slots: Vec<Slot>,
    pool: rayon::ThreadPool,
    seed: u64,
    options: VecArenaOptions,
    out: StepOutput,
}

impl VecArena {
    /// `envs` arenas of `cfg`, reset with `seed`.
    pub fn new(
        cfg: ScenarioConfig,
        envs: usize,
        seed: u64,
        options: VecArenaOptions,
    ) -> Result<Self, SimError> {
        if envs == 0 {
            return Err(SimError::Invalid("a VecArena needs at least one env".into()));
        }
        if options.threads == Some(0) {
            return Err(SimError::Invalid("threads must be >= 1".into()));
        }
        cfg.validate()
            .map_err(|(key, reason)| crate::scenario::ScenarioError::new("<config>", key, reason))?;
        crate::memory::check_fits(&cfg, envs, 0, crate::memory::available_bytes())?;
        let cfg = Arc::new(cfg);
        let mut builder = rayon::ThreadPoolBuilder::new();
        if let Some(t) = options.threads {
            builder = builder.num_threads(t);
        }
        let pool = builder
            .thread_name(|i| format!("corral-sim-{i}"))
            .build()
            .map_err(|e| SimError::Invalid(format!("cannot start worker threads: {e}")))?;
        let slots = (0..envs)
            .map(|_| Slot { arena: Arena::new(cfg.clone()), episodes: 0, needs_reset: false })
            .collect();
        let mut v = Self { out: StepOutput::new(&cfg, envs), cfg, slots, pool, seed, options };
        v.reset(Some(seed), None)?;
        Ok(v)
    }

    /// Resets the envs selected by `mask` (all when `None`). A new `seed` replaces the base
    /// seed and restarts the episode count of the reset envs, so `reset(Some(s))` replays
    /// exactly the episodes of a fresh `VecArena` built with seed `s`.
    pub fn reset(&mut self, seed: Option<u64>, mask: Option<&[bool]>) -> Result<&StepOutput, SimError> {
        if let Some(m) = mask {
            if m.len() != self.slots.len() {
                return Err(SimError::MaskLength { expected: self.slots.len(), got: m.len() });
            }
        }
        if let Some(s) = seed {
            self.seed = s;
        }
        let base = self.seed;
        let first = self.options.first_env;
        let raw = self.out.raw();
        let restart = seed.is_some();
        let observe = !self.options.skip_observations;
        self.pool.install(|| {
            self.slots.par_iter_mut().enumerate().try_for_each(|(e, slot)| -> Result<(), SimError> {
                // SAFETY: each env index is visited by exactly one worker, and `self.out`
                // is not otherwise touched during this parallel section.
                let mut out = unsafe { raw.env(e) };
                let selected = mask.is_none_or(|m| m[e]);
                out.reset[0] = selected;
                out.episode_done[0] = false;
                out.metrics.fill(f32::NAN);
                if !selected {
                    return Ok(());
                }
                if restart {
                    slot.episodes = 0;
                }
                slot.start_episode(base, first + e as u64, &mut out, observe)
            })
        })?;
        Ok(&self.out)
    }

    /// Steps every env. `actions[k]` is `f32 (envs, robots of kind k, act_dim)` flattened;
    /// values are clamped to `[-1, 1]`; NaN or infinite values are an error and nothing moves.
    pub fn step(&mut self, actions: [&[f32]; RobotKind::COUNT]) -> Result<&StepOutput, SimError> {
        let envs = self.slots.len();
        for kind in RobotKind::ALL {
            let a = actions[kind as usize];
            let (n, dim) = (self.cfg.robots.count(kind), kind.act_dim());
            let expected = envs * n * dim;
            if a.len() != expected {
                return Err(SimError::ActionShape { kind, expected, envs, robots: n, act_dim: dim, got: a.len() });
            }
            if let Some(pos) = a.iter().position(|x| !x.is_finite()) {
                return Err(SimError::NonFiniteAction {
                    kind,
                    env: pos / (n * dim),
                    robot: (pos / dim) % n,
                    component: pos % dim,
                    value: a[pos],
                });
            }
        }
        let base = self.seed;
        let first = self.options.first_env;
        let autoreset = self.options.autoreset;
        let observe = !self.options.skip_observations;
        let raw = self.out.raw();
        let cfg = &self.cfg;
        self.pool.install(|| {
            self.slots.par_iter_mut().enumerate().try_for_each(|(e, slot)| -> Result<(), SimError> {
                // SAFETY: each env index is visited by exactly one worker, and `self.out`
                // is not otherwise touched during this parallel section.
                let mut out = unsafe { raw.env(e) };
                out.episode_done[0] = false;
                out.metrics.fill(f32::NAN);
                if slot.needs_reset {
                    out.reset[0] = true;
                    return slot.start_episode(base, first + e as u64, &mut out, observe);
                }
                out.reset[0] = false;
                let env_actions = RobotKind::ALL.map(|kind| {
                    let row = cfg.robots.count(kind) * kind.act_dim();
                    &actions[kind as usize][e * row..(e + 1) * row]
                });
                slot.arena.step(env_actions);
                out.write_step(&slot.arena, false);
                if observe {
                    slot.arena.observe(&mut out);
                }
                if slot.arena.terminated() || slot.arena.truncated() {
                    slot.arena.metrics().write(cfg, out.metrics);
                    out.episode_done[0] = true;
                    slot.needs_reset = autoreset == AutoReset::NextStep;
                }
                Ok(())
            })
        })?;
        Ok(&self.out)
    }

    /// Deploy: env `e` takes the measured robot states (one per robot, buffer order; see
    /// [`Arena::set_measured`]) instead of a physics step, and its rows of the outputs
    /// (observations, events, rewards) are written for them. Other envs keep their rows.
    pub fn set_measured(&mut self, e: usize, states: &[crate::arena::Measured]) -> Result<&StepOutput, SimError> {
        if e >= self.slots.len() {
            return Err(SimError::Invalid(format!("env {e} out of range: the batch has {} envs", self.slots.len())));
        }
        let slot = &mut self.slots[e];
        slot.arena.set_measured(states)?;
        let raw = self.out.raw();
        // SAFETY: one env's rows, and `self.out` is not otherwise touched meanwhile.
        let mut out = unsafe { raw.env(e) };
        out.reset[0] = false;
        out.episode_done[0] = false;
        out.write_step(&slot.arena, false);
        if !self.options.skip_observations {
            slot.arena.observe(&mut out);
        }
        Ok(&self.out)
    }

    /// The latest outputs.
    pub fn output(&self) -> &StepOutput {
        &self.out
    }

    /// The scenario.
    pub fn config(&self) -> &Arc<ScenarioConfig> {
        &self.cfg
    }

    /// Number of envs.
    pub fn num_envs(&self) -> usize {
        self.slots.len()
    }

    /// Worker threads.
    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }

    /// The base seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The observation spec of the scenario.
    pub fn spec(&self) -> crate::obs::ObsSpec {
        crate::obs::ObsSpec::new(&self.cfg)
    }

    /// Arena `e` (for inspection).
    pub fn arena(&self, e: usize) -> &Arena {
        &self.slots[e].arena
    }
}

impl Slot {
    /// Starts the next episode of env `stream` of base seed `seed` and writes its first state into
    /// `out` (zero rewards; observations unless `observe` is false).
    fn start_episode(&mut self, seed: u64, stream: u64, out: &mut EnvRows<'_>, observe: bool) -> Result<(), SimError> {
        let rngs = episode_rngs(seed, stream, self.episodes);
        self.episodes += 1;
        self.needs_reset = false;
        self.arena.reset(rngs, stream as usize)?;
        out.write_step(&self.arena, true);
        if observe {
            self.arena.observe(out);
        }
        Ok(())
    }
}
