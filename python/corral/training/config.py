"""Training configs (`corral train <config.toml>`): typed dataclasses, parsed once.

A training config names a scenario file plus dotted-key overrides; it never repeats the
scenario's fields. Example::

    scenario = "../scenarios/smoke-2v1.toml"   # relative to this file (or the cwd)
    seed = 0
    num_envs = 16
    num_steps = 64
    total_steps = 100_000
    output = "runs/demo"

    [overrides]                  # dotted scenario keys, on top of every stage
    "arena.width" = 10.0

    [learner]                    # PocaConfig fields (DESIGN §6 defaults)
    lr = 3e-4

    [policies.runner]            # a kind the learner does not train
    policy = "flee"              # learn | flee | random | walk | checkpoint
    sense = "grid"
    speed = 0.5

    [[curriculum]]               # Stage fields; none: the run is one stage
    name = "catchers"
    steps = 200_000
    overrides = { "robots.observer.count" = 0 }
    policies = { runner = { policy = "flee", speed = 0.5 } }   # this stage only
    learner = { epochs = 3 }     # this stage only (not the network shapes)
    mix = { runner = { policy = "flee" } }   # instead of what would play, in ...
    mix_share = 0.5              # ... this share of the episodes (drawn per env at reset)
    teacher = { team = "greedy", kinds = ["catcher"], envs = 32, weight = 1.0 }   # DAgger

    [selfplay]                   # SelfPlayConfig fields; absent: no self-play pool
    freeze_step = 900_000

Every kind without a `[policies.<kind>]` table (or with `policy = "learn"`) is trained; a
team is trained when all its kinds are. A run whose `[policies]` script a kind has no
self-play pool (a `[selfplay]` table, inherited or not, is ignored with a note), and a stage
with its own `policies` runs without the pool. A file may start with `extends = "<base config>"`:
its tables override the base's key by key (lists, such as the curriculum stages, are
replaced whole), which is how the ablations in `configs/` are written, and `remove = [...]`
takes inherited keys out before that: `/`-separated key paths, `"selfplay"` for a whole
table, `"learner/epochs"` for one key, `"overrides/episode.max_steps"` for a scenario
override (a path the base lacks is an error). An unknown key anywhere is an error that names
the key, its table and the file.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Callable, Mapping

from corral._config import check_keys, from_mapping
from corral.learner.poca_config import PocaConfig

from .run_state import FrozenRunners, RunState  # noqa: F401  (the records' types in signatures)
from .policy_config import CheckpointPolicyConfig, LearnPolicy, PolicyConfig, policy_config, stage_policy

# ----------------------------------------------------------------------------- teacher

#: Teams a stage's `teacher` may name: `greedy` (the baseline, `assignment` as set),
#: `pursuit` (the greedy catchers without the potential field, each after its nearest
#: runner: pure pursuit with the greedy team's high-gain steering and reversing, whose
#: actions are a function of one catcher's own observations) and `checkpoint` (the
#: deterministic actors of a trained run, `path`: an anchor to an earlier team, e.g. the
#: end of a teacher stage, that can be annealed to 0).
TEACHERS = ("greedy", "pursuit", "checkpoint")


@dataclass
class TeacherConfig:
    """A stage's `teacher` table: a scripted team (or a checkpoint's actors) whose actions in
    the learner's own states the learned `kinds` imitate (DAgger), next to their MA-POCA loss
    (`corral.learner.losses.imitation_loss`). A scripted teacher labels a robot only while
    its team sees a runner, a checkpoint one every robot (`training.teacher`)."""

    #: The team (`TEACHERS`): `greedy`, `pursuit` or `checkpoint`.
    team: str = "greedy"
    #: Learned kinds it labels.
    kinds: list[str] = field(default_factory=lambda: ["catcher"])
    #: Envs labelled per step (the first `envs`; a `greedy` teacher costs ~1 ms per env per
    #: step, a `pursuit` one is vectorised and can label every env).
    envs: int = 32
    #: Weight of the imitation term at the stage's start ...
    weight: float = 1.0
    #: ... and at its end, linear in between (over the stage's `steps`, or what is left of
    #: `total_steps` for a last stage without `steps`); equal to `weight`: constant.
    final_weight: float = 0.0
    #: Where the teacher reads the runners: `obs` (the runner entries the kind observes,
    #: the scenario's sensing and relay, what the learner sees) or `state` (the true state).
    sensing: str = "obs"
    #: How the greedy catchers pick their runner: `nearest` (each its own nearest: what one
    #: catcher's observations determine, since they do not hold its teammates) or
    #: `hungarian` (the greedy baseline's one-to-one assignment over the whole team, which
    #: an actor of one catcher cannot infer from its own observations).
    assignment: str = "nearest"
    #: With `team = "checkpoint"`: the checkpoint whose actors label (their `tanh(mean)`);
    #: relative to the config file. Its kinds' observations must be this run's.
    path: str = ""

    def __post_init__(self) -> None:
        if self.team == "checkpoint" and not self.path:
            raise ValueError("a checkpoint teacher needs path = \"<checkpoint.pt>\"")
        if self.team != "checkpoint" and self.path:
            raise ValueError(f"teacher path is for team = \"checkpoint\"; team {self.team!r} is scripted")
        if self.team == "checkpoint" and self.sensing != "obs":
            raise ValueError("a checkpoint teacher reads the learner's observations; sensing must be 'obs'")
        if self.assignment not in ("nearest", "hungarian"):
            raise ValueError(f"teacher assignment must be 'nearest' or 'hungarian', got {self.assignment!r}")
        if self.team not in TEACHERS:
            raise ValueError(f"teacher team must be one of {TEACHERS}, got {self.team!r}")
        self.kinds = [str(k) for k in self.kinds]
        if not self.kinds:
            raise ValueError("teacher kinds must name at least one learned kind")
        if self.envs < 1:
            raise ValueError(f"teacher envs must be >= 1, got {self.envs}")
        if self.weight < 0.0 or self.final_weight < 0.0:
            raise ValueError(f"teacher weights must be >= 0, got weight {self.weight}, final_weight {self.final_weight}")
        if self.sensing not in ("obs", "state"):
            raise ValueError(f"teacher sensing must be 'obs' or 'state', got {self.sensing!r}")

    def weight_at(self, progress: float) -> float:
        """The imitation weight at `progress` in [0, 1] of the stage."""
        p = min(max(progress, 0.0), 1.0)
        return self.weight + (self.final_weight - self.weight) * p


# ----------------------------------------------------------------------------- curriculum


@dataclass
class Stage:
    """One curriculum stage (see `corral.training.curriculum`)."""

    name: str = "stage"
    #: Dotted scenario overrides of the stage.
    overrides: dict[str, Any] = field(default_factory=dict)
    #: Step budget of the stage (env steps); with `metric`, a cap. None: no budget.
    steps: int | None = None
    #: Metric (a name of `env.metric_names`) whose windowed mean advances the stage.
    metric: str | None = None
    #: Value the windowed mean must reach (see `above`).
    threshold: float | None = None
    #: Finished episodes the mean runs over (default 50).
    window: int = 50
    #: True: advance when the mean >= threshold; False: when <= threshold.
    above: bool = True
    #: Env steps before the metric rule may fire (default 0).
    min_steps: int = 0
    #: `kind -> policy` for this stage on top of the run's `[policies]` (e.g. scripted
    #: runners before self-play). A stage with any entry here runs without the self-play
    #: pool: its learned teams train against these policies.
    policies: dict[str, Any] = field(default_factory=dict)
    #: `PocaConfig` fields for this stage on top of the run's `[learner]` (optimisation
    #: only: lr, epochs, num_minibatches, beta, ...; the network shapes stay the run's).
    learner: dict[str, Any] = field(default_factory=dict)
    #: `kind -> policy` (scripted or checkpoint) that plays instead of the stage's own
    #: opponent of that kind (the self-play pool's, or `policies`') in a `mix_share` of the
    #: episodes, drawn per env at every reset; e.g. full-speed flee runners next to the frozen
    #: π_r^T after the freeze, so the team keeps catching both. Only for kinds not learned.
    mix: dict[str, Any] = field(default_factory=dict)
    #: Share of the episodes the `mix` policies play, in (0, 1) when `mix` is given.
    mix_share: float = 0.0
    #: A scripted team the learned kinds imitate in this stage (`TeacherConfig`); None: none.
    teacher: TeacherConfig | None = None
    #: Self-play schedule `per-level`: env steps at the start of this stage in which the
    #: runners learn too (both teams against each other's live policy); then the runners
    #: freeze (this level's π_r) and the catching team trains on against it. None or 0: the
    #: runners play the last frozen policy (the run's latest snapshot before any freeze).
    runner_steps: int | None = None

    def __post_init__(self) -> None:
        arch = sorted(set(self.learner) & set(PocaConfig.ARCH_FIELDS))
        if arch:
            raise ValueError(f"curriculum stage {self.name!r}: learner keys {arch} change the network shapes; "
                             "set them in the run's [learner] table")
        unknown = sorted(set(self.learner) - {f.name for f in fields(PocaConfig)})
        if unknown:
            raise ValueError(f"curriculum stage {self.name!r}: unknown learner keys {unknown}")
        self.learner = dict(self.learner)
        if (self.metric is None) != (self.threshold is None):
            raise ValueError(f"curriculum stage {self.name!r}: give both metric and threshold, or neither")
        if self.steps is not None and int(self.steps) < 1:
            raise ValueError(f"curriculum stage {self.name!r}: steps must be >= 1, got {self.steps}")
        if self.window < 1:
            raise ValueError(f"curriculum stage {self.name!r}: window must be >= 1, got {self.window}")
        if self.runner_steps is not None and int(self.runner_steps) < 0:
            raise ValueError(f"curriculum stage {self.name!r}: runner_steps must be >= 0, got {self.runner_steps}")
        if self.runner_steps and self.policies:
            raise ValueError(f"curriculum stage {self.name!r}: runner_steps needs the self-play pool, "
                             "and a stage with its own policies runs without it")
        if self.mix and not 0.0 < self.mix_share < 1.0:
            raise ValueError(f"curriculum stage {self.name!r}: mix_share must be in (0, 1) with mix, got {self.mix_share}")
        if not self.mix and self.mix_share != 0.0:
            raise ValueError(f"curriculum stage {self.name!r}: mix_share without mix policies")
        if any(isinstance(p, LearnPolicy) for p in self.mix.values()):
            raise ValueError(f"curriculum stage {self.name!r}: mix policies are opponents; 'learn' is not one")
        self.overrides = dict(self.overrides)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "Stage":
        where = f"[[curriculum]] stage {values.get('name', '?')!r}"
        v = dict(values)
        pols = v.get("policies", {})
        if not isinstance(pols, Mapping):
            raise ValueError(f"{where}: policies must be a table of kind = {{ policy = ... }} entries")
        mix = v.get("mix", {})
        if not isinstance(mix, Mapping):
            raise ValueError(f"{where}: mix must be a table of kind = {{ policy = ... }} entries")
        try:
            v["policies"] = {str(k): stage_policy(str(k), p) for k, p in pols.items()}
            v["mix"] = {str(k): stage_policy(str(k), p) for k, p in mix.items()}
            teacher = v.get("teacher")
            if teacher is not None and not isinstance(teacher, TeacherConfig):
                if not isinstance(teacher, Mapping):
                    raise ValueError(f"teacher must be a table like {{ team = \"greedy\" }}, got {teacher!r}")
                v["teacher"] = from_mapping(TeacherConfig, teacher, f"{where} teacher")
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
        return from_mapping(cls, v, where)


# ----------------------------------------------------------------------------- self-play

SCHEDULES = ("time-constrained", "per-level", "alternate")
SAMPLERS = ("latest", "ghost", "delta-uniform")
GATES = ("window", "all")


@dataclass
class SelfPlayConfig:
    """`[selfplay]` table of a training config (see `corral.training.selfplay`)."""

    #: `time-constrained` (paper: one freeze at `freeze_step`), `per-level` (the runners
    #: learn for each stage's `runner_steps`, then freeze, at every curriculum level) or
    #: `alternate` (ghost trainer).
    schedule: str = "time-constrained"
    #: Env steps between snapshots of each learning side (default 20 000).
    save_steps: int = 20_000
    #: T of the time-constrained schedule: env step after which the runners freeze.
    freeze_step: int = 1_000_000
    #: Ω: `latest`, `ghost` or `delta-uniform`.
    sampler: str = "latest"
    #: G: `window` (drop the oldest beyond `window`) or `all`.
    gate: str = "window"
    #: Snapshots kept per side (gate `window`) and drawn from (sampler `ghost`).
    window: int = 10
    #: Env steps between redraws of the opponent candidates (alternate schedule).
    swap_steps: int = 10_000
    #: Probability of the newest snapshot under the `ghost` sampler.
    play_against_latest_model_ratio: float = 0.5
    #: Env steps between switches of the learning team (alternate schedule).
    team_change: int = 100_000
    #: Newest fraction of the pool drawn from under `delta-uniform` (0, 1].
    delta: float = 0.5
    #: Opponent candidates loaded at once (each env draws one of them per episode).
    candidates: int = 4
    #: Elo of a new policy (default 1200).
    initial_elo: float = 1200.0
    #: K-factor of the Elo updates (default 16).
    k_factor: float = 16.0

    def __post_init__(self) -> None:
        for name, allowed in (("schedule", SCHEDULES), ("sampler", SAMPLERS), ("gate", GATES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"[selfplay] {name} must be one of {allowed}, got {getattr(self, name)!r}")
        for name in ("save_steps", "window", "swap_steps", "team_change", "candidates"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"[selfplay] {name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.delta <= 1.0:
            raise ValueError(f"[selfplay] delta must be in (0, 1], got {self.delta}")
        if not 0.0 <= self.play_against_latest_model_ratio <= 1.0:
            raise ValueError("[selfplay] play_against_latest_model_ratio must be in [0, 1]")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "SelfPlayConfig":
        return from_mapping(cls, values, "[selfplay]")


# ----------------------------------------------------------------------------- the run


@dataclass
class TrainConfig:
    """One training run (see the module doc for the TOML layout)."""

    #: Scenario file (TOML); relative paths resolve against the config file, then the cwd.
    scenario: str
    #: Dotted-key scenario overrides on top of every stage, e.g. `{"arena.width": 10.0}`.
    overrides: dict[str, Any] = field(default_factory=dict)
    #: Master seed: weights, envs, action sampling, scripted opponents derive from it.
    seed: int = 0
    #: Arenas stepped together (with `--remote`: the servers' envs instead).
    num_envs: int = 16
    #: Rollout length T per env per update (env steps).
    num_steps: int = 64
    #: Env steps to train for (one env step = one step of every robot of one arena).
    total_steps: int = 100_000
    #: `auto` (cuda when available), `cpu` or `cuda`.
    device: str = "auto"
    #: Torch intra-op threads (0: torch's default).
    threads: int = 0
    #: Rust worker threads for the envs (0: one per core).
    env_threads: int = 0
    #: Output folder (checkpoints, logs, summary, plots).
    output: str = "runs/train"
    #: Checkpoint every this many updates (and at exit).
    checkpoint_every: int = 10
    #: Env steps of actions kept to restore the envs on resume; a checkpoint past it resets
    #: the envs and starts a new log, which bounds the replay time (default 1 000 000).
    replay_limit: int = 1_000_000
    #: Deterministic evaluation episodes at the end (for `summary.json`).
    eval_episodes: int = 16
    #: Every this many checkpoints, one deterministic evaluation episode of the current stage
    #: is recorded as MCAP to `<output>/recordings/step-<env steps>.mcap` (0: never).
    record_every: int = 0
    #: Seconds between plain progress lines when stderr is not a TTY.
    print_every_s: float = 10.0
    #: Learner hyper-parameters.
    learner: PocaConfig = field(default_factory=PocaConfig)
    #: Checkpoint whose weights and value normalisers start the run (fine-tuning a trained
    #: team; relative to the config file). Its architecture must match the learner's; the
    #: optimiser, generators and counters start fresh, and only the teams both train carry
    #: over. Empty: the weights start from `seed`.
    init: str = ""
    #: With `init`: also take the Adam moments and step counts of the parameters the run
    #: shares with the checkpoint at its start (what a stage change inside one run carries,
    #: `carry_over`; kinds that join at a later stage start with a fresh Adam), so a run
    #: started from a stage checkpoint continues it as the pipeline does. A fresh
    #: Adam's first steps move every weight by about the learning rate whatever its gradient:
    #: the paper-escape teacher-free A/B arms started from `stages/stage-6.pt` that way ran
    #: their first updates at approx KL 0.13–0.15 (clip fraction 0.5), where the pipeline's
    #: own stage change ran at 0.017–0.023.
    init_optimizer: bool = False
    #: `kind -> policy` for kinds the learner does not train (absent kinds are learned).
    policies: dict[str, PolicyConfig] = field(default_factory=dict)
    #: `[[curriculum]]` stages; empty: the run is one stage (see `stages`).
    curriculum: list[Stage] = field(default_factory=list)
    #: `[selfplay]` table; None: no self-play pool.
    selfplay: SelfPlayConfig | None = None

    def __post_init__(self) -> None:
        for name in ("num_envs", "num_steps", "total_steps", "checkpoint_every", "replay_limit"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"training config: {name} must be >= 1, got {getattr(self, name)}")
        if self.init_optimizer and not self.init:
            raise ValueError("training config: init_optimizer takes the Adam state of `init`; set init too")
        if int(self.record_every) < 0:
            raise ValueError(f"training config: record_every must be >= 0, got {self.record_every}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"training config: device must be auto, cpu or cuda, got {self.device!r}")
        levels = [s.name for s in self.curriculum if s.runner_steps]
        per_level = self.selfplay is not None and self.selfplay.schedule == "per-level"
        if levels and not per_level:
            raise ValueError(f"training config: stages {levels} set runner_steps, which only the [selfplay] "
                             "schedule \"per-level\" reads")
        if per_level and not levels:
            raise ValueError("training config: [selfplay] schedule \"per-level\" needs runner_steps in at least one "
                             "[[curriculum]] stage (the runners would never learn)")
        for s in self.curriculum:
            if s.runner_steps and s.steps is not None and int(s.runner_steps) > int(s.steps):
                raise ValueError(f"curriculum stage {s.name!r}: runner_steps {s.runner_steps} exceed the stage's "
                                 f"steps {s.steps}")
            if s.runner_steps and s.mix and "runner" in s.mix:
                raise ValueError(f"curriculum stage {s.name!r}: mix replaces the runners while they learn "
                                 "(runner_steps); mix them in a stage without runner_steps")

    @property
    def stages(self) -> list[Stage]:
        """The curriculum, or one stage named `train` without overrides."""
        return list(self.curriculum) or [Stage("train")]

    def learned(self, kind: str) -> bool:
        """Whether the config leaves `kind` to the learner."""
        return isinstance(self.policies.get(kind, LearnPolicy()), LearnPolicy)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any], base: str | os.PathLike[str] | None = None) -> "TrainConfig":
        """A config from a parsed TOML table (or `to_dict()`); `base` is the folder relative
        paths start from."""
        check_keys(cls, values, "training config")
        if "scenario" not in values:
            raise ValueError("training config: missing key 'scenario' (path of a scenario file)")
        v = dict(values)
        v["learner"] = PocaConfig.from_dict(v.get("learner", {}))
        policies = v.get("policies", {})
        if not isinstance(policies, Mapping):
            raise ValueError("training config: policies must be a table of [policies.<kind>] tables")
        v["policies"] = {str(k): _resolved(policy_config(str(k), p), base) for k, p in policies.items()}
        v["overrides"] = dict(v.get("overrides", {}))
        v["curriculum"] = [Stage.from_dict(s) for s in v.get("curriculum", [])]
        for st in v["curriculum"]:
            st.policies = {k: _resolved(p, base) for k, p in st.policies.items()}
            st.mix = {k: _resolved(p, base) for k, p in st.mix.items()}
            if st.teacher is not None and st.teacher.path:
                st.teacher.path = resolve_path(st.teacher.path, base)
        if v.get("selfplay") is not None:
            v["selfplay"] = SelfPlayConfig.from_dict(v["selfplay"])
        v["scenario"] = resolve_path(str(v["scenario"]), base)
        if v.get("init"):
            v["init"] = resolve_path(str(v["init"]), base)
        return cls(**v)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (`config.json`, checkpoints, `summary.json`); `from_dict` reads it back."""
        out = {f.name: getattr(self, f.name) for f in fields(self)}
        out["learner"] = asdict(self.learner)
        out["policies"] = {k: asdict(p) for k, p in self.policies.items()}
        out["curriculum"] = [asdict(s) for s in self.curriculum]  # stage policies become plain tables
        out["selfplay"] = None if self.selfplay is None else asdict(self.selfplay)
        out["overrides"] = dict(self.overrides)
        return out


def _resolved(pol: PolicyConfig, base: str | os.PathLike[str] | None,
              find: Callable[[str], str] | None = None) -> PolicyConfig:
    """A checkpoint policy's `path` resolved like the config's other paths (`resolve_path`
    against `base`, or `find`)."""
    if isinstance(pol, CheckpointPolicyConfig):
        return replace(pol, path=find(pol.path) if find is not None else resolve_path(pol.path, base))
    return pol


def resolve_path(path: str, base: str | os.PathLike[str] | None) -> str:
    """`path` as given when absolute; else against `base` when that file exists; else as is."""
    p = Path(path)
    if p.is_absolute() or base is None:
        return str(p)
    candidate = Path(base) / p
    return str(candidate) if candidate.exists() else str(p)


def locate_stored(stored: str, checkpoint: str | os.PathLike[str]) -> str | None:
    """A file path stored in a checkpoint's config, found from here. Stored paths are
    relative to where the run was started (`configs/../scenarios/paper-sim.toml` for a run
    started at the repo root), so one is looked up there (the cwd) first, then against the
    checkpoint's folder and each folder above it (a checkpoint shipped inside the repo,
    evaluated from anywhere); None when none holds it."""
    p = Path(stored)
    if p.is_absolute() or p.exists():
        return stored
    folder = Path(checkpoint).resolve().parent
    for base in (folder, *folder.parents):
        candidate = os.path.normpath(base / p)  # lexically, as the path was built
        if os.path.isfile(candidate):
            return candidate
    return None


def checkpoint_scenario(stored: str, checkpoint: str | os.PathLike[str]) -> str:
    """The scenario file a checkpoint's config names (`locate_stored`); an error names the
    path and the folders tried."""
    found = locate_stored(stored, checkpoint)
    if found is None:
        raise ValueError(f"{checkpoint}: its config's scenario {stored!r} is not a file under the current folder "
                         f"nor under {Path(checkpoint).resolve().parent} or a folder above it; pass --scenario")
    return found


def checkpoint_stage(cfg: "TrainConfig", state: "RunState | FrozenRunners | None" = None) -> "Stage":
    """The stage of `cfg` a checkpoint's team is at: its run state's, or the last stage (the
    one a finished run ends with) when it has no curriculum state."""
    at = None if state is None else state.stage_index
    return cfg.stages[len(cfg.stages) - 1 if at is None else at]


def stage_overrides(cfg: "TrainConfig", state: "RunState | FrozenRunners | None" = None) -> dict[str, Any]:
    """The scenario overrides of the team a run holds: those of its `checkpoint_stage`, the
    run's own `overrides` on top (as `Curriculum.overrides`)."""
    return {**checkpoint_stage(cfg, state).overrides, **cfg.overrides}


def checkpoint_play_scenario(state: "RunState | FrozenRunners", checkpoint: str | os.PathLike[str], scenario: str | None = None,
                             cfg: "TrainConfig | None" = None, **overrides: Any) -> Any:
    """The scenario a checkpoint's team plays, the one answer of every command that loads a
    checkpoint (`corral evaluate`, `export`, the frozen-runner export): the scenario file of
    its config (found by `checkpoint_scenario`; `scenario` replaces it) with the overrides of
    its stage (`stage_overrides`) and `overrides` on top; `cfg`: that config when the
    caller has parsed it already. Raises `ValueError` naming the checkpoint when it holds no
    config and no `scenario` is given."""
    import corral

    values = state.config
    if values is None:
        if scenario is None:
            raise ValueError(f"{checkpoint}: no training config inside; pass --scenario")
        return corral.load_scenario(scenario, **overrides)
    cfg = cfg or checkpoint_config(values, checkpoint)
    return corral.load_scenario(scenario or checkpoint_scenario(cfg.scenario, checkpoint),
                                **{**stage_overrides(cfg, state), **overrides})


def checkpoint_config(values: Mapping[str, Any], checkpoint: str | os.PathLike[str]) -> "TrainConfig":
    """The training config stored in a checkpoint, with its checkpoint policies' paths (the
    frozen runners of `configs/paper.toml`, ...) found like `locate_stored` (left as stored
    when not found: a policy the caller replaces need not exist). The scenario path stays
    as stored; `checkpoint_scenario` finds it."""
    cfg = TrainConfig.from_dict(values)

    def find(path: str) -> str:
        return locate_stored(path, checkpoint) or path

    cfg.policies = {k: _resolved(p, None, find) for k, p in cfg.policies.items()}
    for st in cfg.curriculum:
        st.policies = {k: _resolved(p, None, find) for k, p in st.policies.items()}
        st.mix = {k: _resolved(p, None, find) for k, p in st.mix.items()}
        if st.teacher is not None and st.teacher.path:
            st.teacher.path = find(st.teacher.path)
    return cfg


def _merge(base: Mapping[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """`top` over `base`: tables merge key by key, everything else (lists too) replaces."""
    out = dict(base)
    for k, v in top.items():
        out[k] = _merge(out[k], v) if isinstance(v, Mapping) and isinstance(out.get(k), Mapping) else v
    return out


def _read_table(path: Path, depth: int = 0) -> dict[str, Any]:
    """A config file's table with its `extends = "<file>"` chain merged in (the extending
    file wins) and its paths (`scenario`, `init`, policy `path`s) resolved against the file
    that names them."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    try:
        with path.open("rb") as f:
            table = tomllib.load(f)
    except OSError as e:
        raise ValueError(f"cannot read training config {path}: {e.strerror}") from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: {e}") from None
    if "scenario" in table:
        table["scenario"] = resolve_path(str(table["scenario"]), path.parent)
    # The other file paths too (`init`, checkpoint policies of the run, its stages and
    # mixes): against this file, so a config extending it from another folder finds them.
    if "init" in table:
        table["init"] = resolve_path(str(table["init"]), path.parent)
    stages = [st for st in table.get("curriculum", []) if isinstance(st, dict)]
    for pols in (table.get("policies"), *(st.get(k) for st in stages for k in ("policies", "mix"))):
        for pol in (pols or {}).values() if isinstance(pols, dict) else ():
            if isinstance(pol, dict) and "path" in pol:
                pol["path"] = resolve_path(str(pol["path"]), path.parent)
    for st in stages:
        teacher = st.get("teacher")
        if isinstance(teacher, dict) and "path" in teacher:
            teacher["path"] = resolve_path(str(teacher["path"]), path.parent)
    parent = table.pop("extends", None)
    remove = table.pop("remove", None)
    if parent is None:
        if remove is not None:
            raise ValueError(f"{path}: `remove` takes keys out of the config a file extends; this one has no `extends`")
        return table
    if depth > 8:
        raise ValueError(f"{path}: `extends` chain deeper than 8 files")
    base = _read_table(Path(resolve_path(str(parent), path.parent)), depth + 1)
    return _merge(_removed(base, remove, path), table)


def _removed(base: dict[str, Any], remove: Any, path: Path) -> dict[str, Any]:
    """`base` without the inherited keys `remove` names: a list of `/`-separated key paths
    (`"selfplay"` a whole table, `"learner/epochs"` one key, `"overrides/episode.max_steps"`
    a scenario override: dots belong to override keys, so the separator is `/`). A path the
    base lacks is an error that names it and the file."""
    if remove is None:
        return base
    if not isinstance(remove, list) or not all(isinstance(r, str) and r for r in remove):
        raise ValueError(f"{path}: `remove` must be a list of key paths such as \"selfplay\" or \"learner/epochs\", "
                         f"got {remove!r}")
    import copy

    out = copy.deepcopy(base)
    for entry in remove:
        *parents, last = entry.split("/")
        table: Any = out
        for i, key in enumerate(parents):
            table = table.get(key) if isinstance(table, dict) else None
            if not isinstance(table, dict):
                raise ValueError(f"{path}: remove {entry!r}: the extended config has no table {'/'.join(parents[:i + 1])!r}")
        if not isinstance(table, dict) or last not in table:
            raise ValueError(f"{path}: remove {entry!r}: the extended config has no key {entry!r}")
        del table[last]
    return out


def load_train_config(path: str | os.PathLike[str]) -> TrainConfig:
    """Parses a training config file (following `extends`); errors name the file."""
    path = Path(path)
    table = _read_table(path)
    try:
        return TrainConfig.from_dict(table, base=path.parent)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{path}: {e}") from None
