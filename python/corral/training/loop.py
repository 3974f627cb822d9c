"""The training loop of `corral train`: one loop for every run.

A plain run is a one-stage curriculum without a self-play pool. Reads top to bottom:

    sources (envs, learner, opponents, logs)  →  until total_steps:
        advance (stage, freeze, opponents) → collect → update → log → checkpoint
    →  final evaluation, PNGs, `summary.json` (schema in `corral.training.summary`)

Outputs in the run folder: `config.json` (the resolved config), `checkpoint.pt` (every
`checkpoint_every` updates and at the end), `actions.bin` (the env replay log, see
`corral.training.replay`), `selfplay/<side>/` (the pools), TensorBoard events under `tb/`
(tags in `corral.training.log`; a `scalars.csv` instead without TensorBoard),
`summary.json` and the two PNGs.

Nothing a run trains is cut by bookkeeping: checkpoints leave the envs running; a stage
change and the self-play freeze carry the weights, Adam moments, value normalisers and
generators of everything that stays (`sources.carry_over`); a new opponent set continues
the episodes in flight. Only a stage change restarts the envs (its scenario differs).
`corral train --resume <dir>` restores the checkpoint and replays the logged actions, so a
run killed at any point continues bit-for-bit from its last checkpoint (on CPU).

With `remote` server ids the rollouts come from `corral-server` instances: each stage runs
on the servers among them that serve its scenario (the stage's overrides applied; start
them with `--set key=value`). The final evaluation runs in process.
"""

from __future__ import annotations

import functools
import json
import sys
import time
from dataclasses import replace
from collections import deque
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch

import corral
from corral.learner.checkpoint import read_checkpoint, save_checkpoint
from corral.learner.evaluation import summarize
from corral.learner.networks import with_network_grids
from corral.learner.poca import PocaLearner
from corral.learner.policies import ActorPolicy
from corral.learner.rollout import Collector
from corral.provenance import provenance
from corral.spec import Spec, team_layouts
from corral.remote import RemoteVecEnv

from .config import LearnPolicy, TrainConfig
from .curriculum import Curriculum
from .log import Progress, RunRecord, ScalarLog, Throughput
from .replay import ActionLog, LoggedEnv
from .selfplay import EpisodeHooks, SelfPlay
from .teacher import ScriptedTeacher
from .sources import MixedSource, build_sources, carry_over, trained_teams
from .summary import final_evaluation, plots, record_episode, stage_metrics, write_summary

#: Finished training episodes a stage's `final_train_metrics` average over.
STAGE_WINDOW = 100


def env_seed(seed: int, update: int) -> int:
    """Env reset seed after `update` updates (independent streams per update)."""
    return int(np.random.SeedSequence([seed, update, 0xC0AA]).generate_state(1)[0])


def choose_device(name: str) -> torch.device:
    """`auto`: cuda when available, else cpu."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


class Envs:
    """Builds the env of a stage: in process, or from the `remote` servers serving it."""

    def __init__(self, cfg: TrainConfig, remote: Sequence[str] | None, connect: Sequence[str] | None) -> None:
        self.cfg, self.remote, self.connect = cfg, list(remote or []), connect
        self._served: dict[str, Any] = {}  # server id -> the Scenario it serves

    def build(self, scenario: Any, stage: int) -> Any:
        if not self.remote:
            # PERF: the env writes the grids in the form the encoders take (`grid_channels`).
            scenario = with_network_grids(scenario, self.cfg.learner.grid_target)
            return corral.VecEnv(scenario, self.cfg.num_envs, seed=self.cfg.seed + 101 * stage,
                                 threads=self.cfg.env_threads or None)
        if not self._served:
            for sid in self.remote:
                probe = RemoteVecEnv([sid], connect=self.connect)
                self._served[sid] = corral.Scenario.from_toml(probe.scenario_toml, f"server {sid}")
                probe.close()
        ids = [sid for sid, sc in self._served.items() if sc == scenario]
        if not ids:
            served = {sid: sc.id for sid, sc in self._served.items()}
            raise ValueError(f"--remote: no server serves the scenario of stage {stage} ({scenario.id}, "
                             f"overrides {self.cfg.stages[stage].overrides}); servers serve {served}")
        return RemoteVecEnv(ids, connect=self.connect)


def _warm_start(learner: PocaLearner, state: Mapping[str, Any], path: str, quiet: bool = False) -> None:
    """`learner.load_weights(state)` with the checkpoint's name in every error (and a line
    on stderr saying what was loaded, unless `quiet`)."""
    try:
        loaded = learner.load_weights(state, partial=True)
    except ValueError as e:
        raise ValueError(f"init {path}: {e}") from None
    if not loaded:
        raise ValueError(f"init {path}: no actor or critic tensor of this run's kinds and teams in the checkpoint")
    total = sum(1 for g in (learner.actors, learner.critics) for _ in g.state_dict())
    if not quiet:
        print(f"[train] init: {len(loaded)} of {total} weight tensors from {path}", file=sys.stderr)


def train(
    cfg: TrainConfig,
    out: Path,
    resume: bool = False,
    progress: bool = True,
    remote: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Runs (or resumes) a training run into `out`; returns the summary dict."""
    # ------------------------------------------------------------------ sources
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    device = choose_device(cfg.device)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "checkpoint.pt"
    payload = read_checkpoint(ckpt) if resume else None
    extra: dict[str, Any] = {} if payload is None else payload["extra"]
    # Every session that wrote into the run (a resumed run lists each), newest last.
    sessions = list(extra.get("provenance", [])) + [provenance()]
    if payload is None:
        (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
    cur = Curriculum(cfg.stages)
    record = RunRecord()
    update, env_steps = int(extra.get("update", 0)), int(extra.get("env_steps", 0))
    wall_before, stage_wall = float(extra.get("wall_time_s", 0.0)), float(extra.get("stage_wall_s", 0.0))
    stages_done: list[dict[str, Any]] = list(extra.get("stages", []))
    stage_rows: deque[np.ndarray] = deque((np.asarray(r, np.float32) for r in extra.get("stage_rows", [])),
                                          maxlen=STAGE_WINDOW)
    if payload is not None:
        cur.load_state_dict(extra["curriculum"])
        record.load_state_dict(extra["record"])
    envs = Envs(cfg, remote, connect)
    scenario = corral.load_scenario(cfg.scenario, **cur.overrides(cfg.overrides))
    env = envs.build(scenario, cur.index)
    spec = Spec.parse(env.spec)
    # A run whose `[policies]` script a kind has no self-play pool, whatever `[selfplay]` it
    # inherits: the scripted kinds play as configured in every stage.
    scripted_run = any(not isinstance(p, LearnPolicy) for p in cfg.policies.values())
    if cfg.selfplay is not None and scripted_run and progress:
        print(f"[train] [policies] script {sorted(cfg.policies)}: no self-play pool ([selfplay] ignored)", file=sys.stderr)
    sp = None if cfg.selfplay is None or scripted_run else SelfPlay(cfg.selfplay, spec.kind_team, out / "selfplay", cfg.seed)
    if sp is not None:
        sp.metric_names = list(spec.metrics)
        if payload is not None:
            sp.load_state_dict(extra["selfplay"])
    # The critic and value normaliser of a team the learner drops (the runners at a freeze),
    # kept for the stage in which it learns again (`per-level` self-play).
    parked: dict[str, Any] = dict(extra.get("parked", {}))
    actions = ActionLog(out / "actions.bin")
    enc = dict(cfg.learner.encoder_kwargs())

    def learner_cfg() -> Any:
        """The run's learner config with the current stage's optimisation overrides."""
        return replace(cfg.learner, **cur.stage.learner) if cur.stage.learner else cfg.learner

    def policies() -> dict[str, Any]:
        """The run's policies with the current stage's on top."""
        return {**cfg.policies, **cur.stage.policies}

    def pooled() -> bool:
        """Whether the self-play pool plays this stage (a stage with its own policies, such
        as scripted runners before self-play, runs without it; a run with scripted
        `[policies]` has no pool)."""
        return sp is not None and not cur.stage.policies

    def teams_for(spec: Spec, step: int) -> list[str]:
        if not pooled():
            return trained_teams(spec, policies())
        return [t for t in sp.learning(step) if t in team_layouts(spec)]

    def make_collector(env: Any, learner: PocaLearner, spec: Spec, seed: int) -> Collector:
        sources = build_sources(spec, policies(), seed, device)
        hooks: list[Any] = []
        if pooled():
            frozen = sp.build_sources(spec, env_steps, env.num_envs, seed, device, cfg.learner.hidden,
                                      cfg.learner.log_std_init, enc)
            sources.update(frozen)
            hooks.append(sp.observe)
        sources = {k: v for k, v in sources.items() if k not in learner.kinds}
        mix = {k: p for k, p in cur.stage.mix.items() if k in spec.kinds}
        if mix:
            learned = sorted(set(mix) & set(learner.kinds))
            if learned:
                raise ValueError(f"curriculum stage {cur.stage.name!r}: mix {learned} while they learn; "
                                 "mix replaces opponents only (after the self-play freeze, or scripted kinds)")
            alts = build_sources(spec, mix, seed + 7777, device)
            mixed = MixedSource({k: sources[k] for k in mix}, alts, cur.stage.mix_share, env.num_envs, seed + 7778)
            sources.update({k: mixed for k in mix})
            hooks = [lambda info, f=h: f(mixed.without_alt(info)) for h in hooks] + [lambda info: mixed.on_reset(np.asarray(info["reset"]))]
        teacher = None
        if cur.stage.teacher is not None:
            teacher = ScriptedTeacher(cur.stage.teacher, env, list(learner.kinds), seed + 9001)
        return Collector(EpisodeHooks(LoggedEnv(env, actions), hooks), learner, cfg.num_steps, sources, teacher)

    def imitation_weight() -> float:
        """The current stage's teacher weight at this point of the stage (0 without one)."""
        tc = cur.stage.teacher
        if tc is None:
            return 0.0
        length = cur.stage.steps if cur.stage.steps is not None else cfg.total_steps - cur.stage_start
        return tc.weight_at((env_steps - cur.stage_start) / max(length, 1))

    def opponents() -> tuple[Any, ...]:
        if not pooled():
            return ()
        return tuple((s, tuple(sp.opponent_ids(s, env_steps))) for s in ("catching", "runner"))

    @functools.cache
    def warm_state() -> Mapping[str, Any]:
        """The learner state of `cfg.init`, read once."""
        return read_checkpoint(cfg.init)["learner"]

    def begin_level() -> None:
        if pooled():
            sp.begin_level(cur.index, cur.stage.name, cur.stage_start, cur.stage.runner_steps)

    def rejoin(old: PocaLearner, new: PocaLearner) -> None:
        """Parks the critics and value normalisers of the teams `new` drops; gives the teams
        it takes up again theirs back."""
        for team in old.teams:
            if team not in new.teams:
                st = old.state_dict()
                parked[team] = {"critics": {k: v for k, v in st["critics"].items() if k.startswith(f"{team}.")},
                                "value_norm": {k: v for k, v in st["value_norm"].items() if k == team}}
        for team in new.teams:
            if team not in old.teams and team in parked:
                got = parked.pop(team)
                mine = new.critics.state_dict()
                new.critics.load_state_dict({**mine, **{k: v for k, v in got["critics"].items()
                                                        if k in mine and mine[k].shape == v.shape}})
                for k, v in got["value_norm"].items():
                    new.value_norm[k].load_state_dict(v)

    begin_level()
    if payload is None:
        warm = warm_state() if cfg.init else None
        init = None
        if sp is not None:
            init = PocaLearner(spec, learner_cfg(), seed=cfg.seed, device=device)
            if warm is not None:
                _warm_start(init, warm, cfg.init, quiet=not progress)
            sp.maybe_snapshot(0, init.actors, force=True)
        learner = PocaLearner(spec, learner_cfg(), seed=cfg.seed, device=device, teams=teams_for(spec, 0))
        if init is not None:
            carry_over(init, learner)
        elif warm is not None:
            _warm_start(learner, warm, cfg.init, quiet=not progress)
        collector_seed = cfg.seed
        collector = make_collector(env, learner, spec, collector_seed)
        collector.reset(seed=env_seed(cfg.seed, update))
    else:
        learner = PocaLearner(spec, learner_cfg(), seed=cfg.seed, device=device, teams=payload["learner"]["teams"])
        learner.load_state_dict(payload["learner"])
        collector_seed = int(extra["collector_seed"])
        collector = make_collector(env, learner, spec, collector_seed)
        collector.load_state_dict(payload["collector"])
        obs, info = actions.replay(env, extra["actions"])
        collector.adopt(obs, info["alive"], info.get("global_state"))
    key = opponents()

    log = ScalarLog(out, purge_step=env_steps if payload is not None else None)
    bar = Progress(cfg.total_steps, env_steps, cfg.print_every_s, progress)
    perf = Throughput(epochs=learner_cfg().epochs)
    t_start = stage_t0 = time.monotonic()

    def stage_record(end: int) -> dict[str, Any]:
        wall = stage_wall + time.monotonic() - stage_t0
        rec = {"name": cur.stage.name, "index": cur.index, "start_step": cur.stage_start, "steps": end - cur.stage_start,
               "wall_time_s": wall, "sps": (end - cur.stage_start) / wall if wall > 0 else None, "scenario": scenario.id,
               "overrides": cur.overrides(cfg.overrides), "final_train_metrics": stage_metrics(list(stage_rows), list(spec.metrics)),
               "episodes_in_window": len(stage_rows), "checkpoint": f"stages/stage-{cur.index}.pt"}
        if sp is not None:
            rec["elo"] = dict(sp.live_elo)
            rec["pool_elo"] = {s: [x.elo for x in p.snapshots] for s, p in sp.pools.items()}
        return rec

    def eval_sources() -> dict[str, Any]:
        """Deterministic policies of the learned kinds, and the pool's current opponents."""
        sources: dict[str, Any] = {kind: learner.snapshot(kind, deterministic=True) for kind in learner.actors}
        if pooled():
            for kind, src in sp.sources.items():
                sources.setdefault(kind, ActorPolicy(src.policies[kind][0].actor, device, True))
        return sources

    checkpoints = 0

    def checkpoint(path: Path = ckpt) -> None:
        """Writes the run's state to `path`: `checkpoint.pt` (what `--resume` continues), or
        a stage's end, `stages/stage-<index>.pt`, the team as that stage left it (learner,
        counters and config: for `corral eval --team learned:...`, not for resuming)."""
        state = {"update": update, "env_steps": env_steps, "wall_time_s": wall_before + time.monotonic() - t_start,
                 "stage_wall_s": stage_wall + time.monotonic() - stage_t0, "config": cfg.to_dict(),
                 "curriculum": cur.state_dict(), "stages": stages_done, "record": record.state_dict(),
                 "stage_rows": [r.tolist() for r in stage_rows], "collector_seed": collector_seed,
                 "actions": actions.state_dict(), "selfplay": None if sp is None else sp.state_dict(),
                 "parked": parked, "provenance": sessions}
        if path != ckpt:
            save_checkpoint(path, learner, None, state)
            return
        save_checkpoint(ckpt, learner, collector, state)
        if sp is not None:
            sp.prune_files()
        log.flush()

    log.add("curriculum/stage", float(cur.index), env_steps)
    try:
        while env_steps < cfg.total_steps:
            # ---------------------------------------------------------- advance (stage, freeze, opponents)
            stage_changed = cur.due(env_steps)
            if stage_changed:
                checkpoint(out / "stages" / f"stage-{cur.index}.pt")
                stages_done.append(stage_record(env_steps))
                cur.advance(env_steps)
                stage_rows.clear()
                stage_wall, stage_t0 = 0.0, time.monotonic()
                scenario = corral.load_scenario(cfg.scenario, **cur.overrides(cfg.overrides))
                env = envs.build(scenario, cur.index)
                spec = Spec.parse(env.spec)
                bar.note(f"step {env_steps}: curriculum stage {cur.index} ({cur.stage.name})")
                begin_level()
            if pooled() and sp.freeze_due(env_steps):
                sp.maybe_snapshot(env_steps, {k: a for k, a in learner.actors.items() if spec.kind_team[k] == "runner"},
                                  force=True)
                row = sp.freeze(env_steps)
                level = "" if row is None else (f" (stage {row['stage']} level: runner Elo {row['runner_elo']:.0f}, catching "
                                                f"win rate {row['catching_win_rate'] or 0:.2f})")
                bar.note(f"step {env_steps}: runners frozen{level}")
            teams = teams_for(spec, env_steps)
            if stage_changed or teams != list(learner.teams):
                old = learner
                learner = PocaLearner(spec, learner_cfg(), seed=cfg.seed + update, device=device, teams=teams)
                copied = carry_over(old, learner)
                if cfg.init:
                    # Kinds new to the learner (observers joining, …) start from the init
                    # checkpoint too; what carried over from the last stage stays.
                    learner.load_weights(warm_state(), partial=True, skip=set(copied), norms=False)
                if sp is not None:
                    sp.load_latest(learner, old)
                    rejoin(old, learner)
            new_key = opponents()
            if stage_changed or new_key != key or collector.learner is not learner:
                latest = None if stage_changed else collector.latest()
                collector_seed = cfg.seed + update
                collector = make_collector(env, learner, spec, collector_seed)
                if latest is None:
                    collector.reset(seed=env_seed(cfg.seed, update))
                else:
                    collector.adopt(*latest)
                key = new_key
            # ---------------------------------------------------------- collect → update
            t0 = time.monotonic()
            buf = collector.collect()
            t1 = time.monotonic()
            learner.imitation_weight = imitation_weight()
            stats = learner.update(buf)
            if cur.stage.teacher is not None:
                stats["imitation_weight"] = learner.imitation_weight
            t2 = time.monotonic()
            roll = collector.pop_stats()
            batch = env.num_envs * cfg.num_steps
            update += 1
            env_steps += batch
            perf.add(batch, t1 - t0, t2 - t1)
            # ---------------------------------------------------------- log
            stage_rows.extend(roll.episode_metrics)
            cur.observe(roll.episode_metrics, spec.metrics)
            record.log_update(log, env_steps, stats, roll, spec.metrics, spec.reward_terms, batch,
                              learner.config.epochs, t1 - t0, t2 - t1)
            log.add("curriculum/stage", float(cur.index), env_steps)
            if pooled():
                sp.maybe_snapshot(env_steps, learner.actors)
            if sp is not None:
                for k, v in sp.scalars().items():
                    log.add(k, v, env_steps)
            bar.update(batch, env_steps, cfg.total_steps, f"stage {cur.index} upd {update} catch "
                       f"{record.last('catch_steps'):.1f} sps {batch / max(t2 - t0, 1e-9):.0f}")
            # ---------------------------------------------------------- checkpoint
            if update % cfg.checkpoint_every == 0:
                if actions.steps * env.num_envs >= cfg.replay_limit:
                    collector.reset(seed=env_seed(cfg.seed, update))
                checkpoint()
                checkpoints += 1
                if cfg.record_every and checkpoints % cfg.record_every == 0:
                    path = out / "recordings" / f"step-{env_steps:09d}.mcap"
                    record_episode(replace(cfg, policies=policies()), scenario, eval_sources(), device, path)
                    bar.note(f"step {env_steps}: recorded an evaluation episode to {path}")
        checkpoint()
        checkpoint(out / "stages" / f"stage-{cur.index}.pt")
    finally:
        bar.close()
        log.close()
        actions.close()
    session_s = time.monotonic() - t_start
    wall = wall_before + session_s
    stages = stages_done + [stage_record(env_steps)]

    # ------------------------------------------------------------------ evaluation, summary
    sources = eval_sources()
    stage_cfg = replace(cfg, policies=policies())
    result = final_evaluation(stage_cfg, scenario, sources, device, record=0)
    files = plots(out, scenario, env.spec, result, record.curves, stages)
    if sp is not None and sp.frozen_runner is not None:
        from .export import export_frozen_runners

        files.append(str(export_frozen_runners(out)))
    return write_summary(out, {
        "scenario": scenario.id, "env_steps": env_steps, "updates": update, "wall_time_s": wall,
        **perf.figures(session_s), "device": str(device), "torch_threads": torch.get_num_threads(),
        "teams_trained": list(learner.teams), "stages": stages, "eval_episodes": int(result["metrics"].shape[0]),
        "final_metrics": summarize(result["metrics"], result["metric_names"]),
        "train_catch_steps_last": record.last("catch_steps"),
        "selfplay": None if sp is None else sp.summary(), "files": files, "config": cfg.to_dict(),
        "provenance": sessions,
    })
