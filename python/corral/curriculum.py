"""Curriculum (paper Fig. 6, DESIGN §6) and the staged, self-play training loop of
`corral train` when a config has `[[curriculum]]` stages or a `[selfplay]` table.

A stage is a set of scenario overrides (which teams are present through the robot counts,
`comms.runner_positions`, obstacle counts, moving obstacles, randomisation ranges) and an
advance rule: a step budget (`steps`), or a metric of the finished training episodes whose
mean over the last `window` episodes reaches `threshold` (`above = false`: falls to it),
after at least `min_steps` (with `steps` then a cap). The last stage runs until
`total_steps`. The config's top-level `[overrides]` apply on top of every stage (that is how
an ablation pins a setting for the whole pipeline). Example::

    [[curriculum]]
    name = "catchers"
    steps = 200_000
    overrides = { "robots.observer.count" = 0, "robots.communication.count" = 0, "comms.runner_positions" = "given" }

    [[curriculum]]
    name = "observers"
    metric = "success"
    threshold = 0.6
    window = 50
    overrides = { "robots.communication.count" = 0 }

Networks carry over between stages (`carry_over`): every actor of a kind in both learners and
every critic entry of the same name and shape is copied (the attention, heads and the
encoders of kinds already there), new kinds start fresh, the value normalisers are kept; the
optimiser restarts (Adam moments of a different parameter set). The stage index, its start
step and the metric window live in the checkpoint; `curriculum/stage` is logged.
"""

from __future__ import annotations

import json
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from corral._config import from_mapping


@dataclass
class Stage:
    """One curriculum stage (see the module doc)."""

    name: str = "stage"
    #: Dotted scenario overrides of the stage.
    overrides: dict[str, Any] = field(default_factory=dict)
    #: Step budget of the stage (env steps); with `metric`, a cap. None: no budget.
    steps: int | None = None
    #: Metric (a name of `env.metric_names`) whose windowed mean advances the stage.
    metric: str | None = None
    threshold: float | None = None
    #: Finished episodes the mean runs over.
    window: int = 50
    #: True: advance when the mean >= threshold; False: when <= threshold.
    above: bool = True
    #: Env steps before the metric rule may fire.
    min_steps: int = 0

    def __post_init__(self) -> None:
        if (self.metric is None) != (self.threshold is None):
            raise ValueError(f"curriculum stage {self.name!r}: give both metric and threshold, or neither")
        if self.steps is not None and int(self.steps) < 1:
            raise ValueError(f"curriculum stage {self.name!r}: steps must be >= 1, got {self.steps}")
        if self.window < 1:
            raise ValueError(f"curriculum stage {self.name!r}: window must be >= 1, got {self.window}")

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> "Stage":
        return from_mapping(cls, values, f"[[curriculum]] stage {values.get('name', '?')!r}")


class Curriculum:
    """Ordered stages and the position in them."""

    def __init__(self, stages: Sequence[Stage]) -> None:
        self.stages = list(stages) or [Stage(name="all")]
        self.index = 0
        self.stage_start = 0  # env step the current stage began at
        self.values: deque[float] = deque(maxlen=self.stage.window)
        self.history: list[dict[str, Any]] = []  # finished stages: name, start, end

    @classmethod
    def from_config(cls, stages: Sequence[Mapping[str, Any]]) -> "Curriculum":
        return cls([Stage.from_dict(s) for s in stages])

    @property
    def stage(self) -> Stage:
        return self.stages[self.index]

    @property
    def last(self) -> bool:
        return self.index == len(self.stages) - 1

    def overrides(self, pinned: Mapping[str, Any]) -> dict[str, Any]:
        """Scenario overrides of the current stage, with `pinned` on top."""
        return {**self.stage.overrides, **pinned}

    def observe(self, metrics: Sequence[np.ndarray], names: Sequence[str]) -> None:
        """Feeds finished episodes' metric rows to the advance rule."""
        if self.stage.metric is None or not len(metrics):
            return
        if self.stage.metric not in names:
            raise ValueError(f"curriculum stage {self.stage.name!r}: unknown metric {self.stage.metric!r}; known: {list(names)}")
        col = list(names).index(self.stage.metric)
        for row in metrics:
            v = float(row[col])
            if np.isfinite(v):
                self.values.append(v)

    def due(self, step: int) -> bool:
        """Whether the current stage is over at env step `step` (never for the last)."""
        if self.last:
            return False
        s, done = self.stage, step - self.stage_start
        if s.steps is not None and done >= s.steps:
            return True
        if s.metric is not None and done >= s.min_steps and len(self.values) == s.window:
            mean = float(np.mean(self.values))
            return mean >= s.threshold if s.above else mean <= s.threshold
        return False

    def advance(self, step: int) -> None:
        self.history.append({"name": self.stage.name, "start": self.stage_start, "end": step})
        self.index += 1
        self.stage_start = step
        self.values = deque(maxlen=self.stage.window)

    def state_dict(self) -> dict[str, Any]:
        return {"index": self.index, "stage_start": self.stage_start, "values": list(self.values),
                "history": list(self.history)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.index = int(state["index"])
        self.stage_start = int(state["stage_start"])
        self.values = deque((float(v) for v in state["values"]), maxlen=self.stage.window)
        self.history = [dict(h) for h in state["history"]]


def carry_over(src: Any, dst: Any) -> list[str]:
    """Copies the weights `src` and `dst` (two `PocaLearner`s) share: actors of common kinds,
    critic entries of the same name and shape, value normalisers of common teams. Returns
    the copied state-dict keys (`actors.<kind>.…`, `critics.<team>.…`)."""
    import torch

    copied: list[str] = []
    for group in ("actors", "critics"):
        s_mod, d_mod = getattr(src, group), getattr(dst, group)
        for name, module in d_mod.items():
            if name not in s_mod:
                continue
            theirs = s_mod[name].state_dict()
            mine = module.state_dict()
            with torch.no_grad():
                for key, t in mine.items():
                    if key in theirs and theirs[key].shape == t.shape:
                        t.copy_(theirs[key].to(t.device))
                        copied.append(f"{group}.{name}.{key}")
    for team, norm in dst.value_norm.items():
        if team in src.value_norm:
            norm.load_state_dict(src.value_norm[team].state_dict())
    return copied


# ----------------------------------------------------------------------------- training loop

#: Metrics reported per stage in `summary.json`.
STAGE_METRICS = ("catch_steps", "success", "observer_follow", "comm_coverage", "robot_collisions",
                 "obstacle_collisions", "runners_caught")


def train_pipeline(cfg: Any, out: Path, resume: bool = False, progress: bool = True) -> dict[str, Any]:
    """`corral train` with a curriculum and/or self-play: returns the summary dict (also in
    `summary.json`, with a `stages` list: steps, wall time, final training metrics, Elo)."""
    import torch

    import corral
    from corral.learner import ActorPolicy, Collector, PocaLearner, read_checkpoint, save_checkpoint
    from corral.learner.evaluation import json_safe, summarize
    from corral.learner.run_config import build_sources, trained_teams
    from corral.learner.spec import team_layouts
    from corral.selfplay import EpisodeHooks, SelfPlay, SelfPlayConfig
    from corral.train import Iteration, Progress, ScalarLog, checkpoint_due, _nanmean, _plots, env_seed, final_evaluation

    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    device = torch.device("cuda" if cfg.device == "auto" and torch.cuda.is_available() else
                          ("cpu" if cfg.device == "auto" else cfg.device))
    out.mkdir(parents=True, exist_ok=True)
    cur = Curriculum.from_config(cfg.curriculum)
    sp = None if cfg.selfplay is None else SelfPlay(SelfPlayConfig.from_dict(cfg.selfplay), out / "selfplay", cfg.seed)
    ckpt = out / "checkpoint.pt"
    update, env_steps, wall_before = 0, 0, 0.0
    curves: dict[str, list[tuple[float, float]]] = {}
    stages_done: list[dict[str, Any]] = []
    payload = None
    if resume:
        payload = read_checkpoint(ckpt)
        extra = payload["extra"]
        update, env_steps, wall_before = int(extra["update"]), int(extra["env_steps"]), float(extra["wall_time_s"])
        curves = {k: [tuple(p) for p in v] for k, v in extra["curves"].items()}
        cur.load_state_dict(extra["curriculum"])
        stages_done = list(extra["stages"])
        if sp is not None:
            sp.load_state_dict(extra["selfplay"])
    else:
        (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    log = ScalarLog(out, purge_step=env_steps if resume else None)
    bar = Progress(cfg.total_steps, env_steps, cfg.print_every_s, progress)
    enc = dict(cfg.learner.encoder_kwargs())

    def build_env() -> tuple[Any, Any]:
        scenario = corral.load_scenario(cfg.scenario, **cur.overrides(cfg.overrides))
        return scenario, corral.VecEnv(scenario, cfg.num_envs, seed=cfg.seed + 101 * cur.index, threads=cfg.env_threads or None)

    def teams_for(spec: Mapping[str, Any]) -> list[str]:
        if sp is None:
            return trained_teams(spec, cfg.policies)
        return [t for t in sp.learning(env_steps) if t in team_layouts(spec)]

    scenario, env = build_env()
    spec = env.spec
    init = None
    if sp is not None:
        sp.metric_names = list(env.metric_names)
        if not resume and not all(len(p) for p in sp.pools.values()):
            init = PocaLearner(spec, cfg.learner, seed=cfg.seed, device=device)
            sp.maybe_snapshot(0, init.actors, force=True)
    teams = teams_for(spec)
    learner = PocaLearner(spec, cfg.learner, seed=cfg.seed, device=device, teams=teams)
    if init is not None:
        carry_over(init, learner)

    def build_collector() -> Any:
        sources = build_sources(spec, {k: v for k, v in cfg.policies.items()}, cfg.seed + update, device)
        hooks = []
        if sp is not None:
            frozen = sp.build_sources(spec, env_steps, cfg.num_envs, cfg.seed + update, device, cfg.learner.hidden,
                                      cfg.learner.log_std_init, enc)
            sources = {**{k: v for k, v in sources.items() if k not in learner.kinds}, **frozen}
            hooks.append(sp.observe)
        sources = {k: v for k, v in sources.items() if k not in learner.kinds}
        col = Collector(EpisodeHooks(env, hooks), learner, cfg.num_steps, sources)
        return col

    collector = build_collector()
    if payload is not None:
        learner.load_state_dict(payload["learner"])
        if payload["collector"] is not None:
            collector.load_state_dict(payload["collector"])
    metric_names = list(env.metric_names)
    term_names = list(spec["reward_terms"])
    stage_t0 = time.monotonic()
    stage_wall = float(payload["extra"].get("stage_wall_s", 0.0)) if payload is not None else 0.0
    stage_rows: deque[np.ndarray] = deque(maxlen=100)

    def checkpoint() -> None:
        extra = {"update": update, "env_steps": env_steps, "wall_time_s": wall_before + time.monotonic() - t_start,
                 "curves": {k: [list(p) for p in v] for k, v in curves.items()}, "config": cfg.to_dict(),
                 "curriculum": cur.state_dict(), "stages": stages_done,
                 "stage_wall_s": stage_wall + time.monotonic() - stage_t0,
                 "selfplay": None if sp is None else sp.state_dict()}
        save_checkpoint(ckpt, learner, collector, extra)

    def stage_record(end: int) -> dict[str, Any]:
        m = np.stack(stage_rows) if stage_rows else np.zeros((0, len(metric_names)), np.float32)
        fin = {n: _nanmean(m[:, metric_names.index(n)]) if len(m) else float("nan")
               for n in STAGE_METRICS if n in metric_names}
        rec = {"name": cur.stage.name, "index": cur.index, "start_step": cur.stage_start, "steps": end - cur.stage_start,
               "wall_time_s": stage_wall + time.monotonic() - stage_t0, "scenario": scenario.id,
               "overrides": cur.overrides(cfg.overrides), "final_train_metrics": fin, "episodes_in_window": int(len(m))}
        if sp is not None:
            rec["elo"] = dict(sp.live_elo)
            rec["pool_elo"] = {s: [x.elo for x in p.snapshots] for s, p in sp.pools.items()}
        return rec

    t_start = time.monotonic()
    steps_at_start = env_steps
    collector.reset(seed=env_seed(cfg.seed, update))
    def make_key() -> tuple[Any, ...]:
        opp = tuple((s, tuple(sp.opponent_ids(s, env_steps))) for s in ("catching", "runner")) if sp else ()
        return (cur.index, tuple(learner.teams), opp)

    def transition() -> None:
        """Stage advance, runner freeze, team change, opponent redraw at `env_steps`."""
        nonlocal scenario, env, spec, learner, collector, key, stage_wall, stage_t0
        rebuild_env = cur.due(env_steps) and env_steps < cfg.total_steps
        if rebuild_env:
            stages_done.append(stage_record(env_steps))
            cur.advance(env_steps)
            stage_rows.clear()
            stage_wall, stage_t0 = 0.0, time.monotonic()
            scenario, env = build_env()
            spec = env.spec
            if progress:
                print(f"[train] step {env_steps}: curriculum stage {cur.index} ({cur.stage.name})", file=sys.stderr, flush=True)
        if sp is not None and sp.freeze_due(env_steps):
            sp.maybe_snapshot(env_steps, {k: a for k, a in learner.actors.items() if k == "runner"}, force=True)
        new_teams = teams_for(spec)
        if rebuild_env or new_teams != list(learner.teams):
            old = learner
            learner = PocaLearner(spec, cfg.learner, seed=cfg.seed + update, device=device, teams=new_teams)
            carry_over(old, learner)
            if sp is not None:
                _load_latest(sp, learner, old)
        new_key = make_key()
        if new_key != key or rebuild_env:
            collector = build_collector()
            collector.reset(seed=env_seed(cfg.seed, update))
            key = new_key
            log.add("curriculum/stage", float(cur.index), env_steps)

    key = make_key()
    if resume:
        transition()
    log.add("curriculum/stage", float(cur.index), env_steps)
    try:
        while env_steps < cfg.total_steps:
            it = Iteration(collector, learner, cfg.num_envs * cfg.num_steps)
            update += 1
            env_steps += it.batch
            if it.roll.episode_metrics:
                stage_rows.extend(it.roll.episode_metrics)
                cur.observe(it.roll.episode_metrics, metric_names)
            it.log(log, env_steps, metric_names, term_names, cfg.learner.epochs, curves)
            log.add("curriculum/stage", float(cur.index), env_steps)
            if sp is not None:
                sp.maybe_snapshot(env_steps, learner.actors)
                for k, v in sp.scalars().items():
                    log.add(k, v, env_steps)
            last = curves.get("catch_steps", [(0, float("nan"))])[-1][1]
            bar.update(it.batch, env_steps, cfg.total_steps, f"stage {cur.index} upd {update} catch {last:.1f}")
            transition()
            checkpoint_due(update, cfg, checkpoint, log, collector)
    finally:
        checkpoint()
        bar.close()
        log.close()
    wall = wall_before + time.monotonic() - t_start
    stages = stages_done + [stage_record(env_steps)]

    sources: dict[str, Any] = {kind: learner.snapshot(kind, deterministic=True) for kind in learner.actors}
    if sp is not None:
        for kind, src in sp.sources.items():
            if kind not in sources:
                sources[kind] = ActorPolicy(src.policies[kind][0].actor, device, True)
    eval_cfg = _EvalConfig(cfg, {k: v for k, v in cfg.policies.items() if k not in sources})
    result = final_evaluation(eval_cfg, scenario, sources, device, record=0)
    final = summarize(result["metrics"], result["metric_names"])
    files = _plots(out, cfg, scenario, spec, result, curves)
    summary = {
        "scenario": scenario.id, "env_steps": env_steps, "updates": update, "wall_time_s": wall,
        "sps": (env_steps - steps_at_start) / max(time.monotonic() - t_start, 1e-9),
        "device": str(device), "teams_trained_last": list(learner.teams), "stages": stages,
        "eval_episodes": int(result["metrics"].shape[0]), "final_metrics": final,
        "selfplay": None if sp is None else sp.summary(), "files": files, "config": cfg.to_dict(),
    }
    summary = json_safe(summary)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary


class _EvalConfig:
    """`cfg` with another `policies` table (final evaluation of self-play runs)."""

    def __init__(self, cfg: Any, policies: Mapping[str, Any]) -> None:
        self._cfg, self.policies = cfg, dict(policies)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._cfg, name)


def _load_latest(sp: Any, learner: Any, old: Any) -> None:
    """Actors of kinds the new learner trains but the old one did not: from the newest
    snapshot of their side (a side that learns again resumes its own policy)."""
    import torch

    from corral.learner.spec import KIND_TEAM

    for kind, actor in learner.actors.items():
        if kind in old.actors:
            continue
        pool = sp.pools[KIND_TEAM[kind]]
        for snap in reversed(pool.snapshots):
            if kind in snap.weights:
                with torch.no_grad():
                    actor.load_state_dict(snap.weights[kind])
                break
