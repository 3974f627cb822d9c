"""The training loop of `corral train`: one loop for every run.

A plain run is a one-stage curriculum without a self-play pool. `Trainer` reads top to
bottom:

    __init__  sources (envs, learner, opponents, logs; or the checkpoint's)
    run       until total_steps: advance (stage, freeze, opponents) → iterate (collect →
              update → log → checkpoint)
    finish    final evaluation, PNGs, `summary.json` (schema in `corral.training.summary`)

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
import os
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
from .run_state import RunState
from .curriculum import Curriculum
from .log import Progress, RunRecord, ScalarLog, Throughput
from .parallel import NullLog, Ranks
from .replay import ActionLog, LoggedEnv
from .selfplay import EpisodeHooks, SelfPlay
from .teacher import ScriptedTeacher
from .sources import MixedSource, WithoutAlt, build_sources, carry_adam, carry_over, trained_teams
from .summary import final_evaluation, plots, record_episode, stage_metrics, write_summary

#: Finished training episodes a stage's `final_train_metrics` average over.
STAGE_WINDOW = 100


def env_seed(seed: int, update: int) -> int:
    """Env reset seed after `update` updates (independent streams per update)."""
    return int(np.random.SeedSequence([seed, update, 0xC0AA]).generate_state(1)[0])


#: The simulator probe of `corral train --probe-sim`: as `corral bench-learner`'s, and as
#: `corral-server bench --envs 64 --threads 1` reads on the same scenario.
SIM_PROBE = {"envs": 64, "threads": 1, "steps": 500}


def cpu_busy(interval: float = 0.5) -> float | None:
    """Cores busy on this machine right now: the share of CPU time not idle (nor waiting on
    I/O or stolen by the hypervisor) over `interval` seconds of `/proc/stat`, times the cores;
    None where there is no `/proc/stat`. Unlike the load average it forgets a job that just
    ended (the build before `make demo`'s training)."""
    def sample() -> list[int]:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:9]]

    try:
        a = sample()
        time.sleep(interval)
        b = sample()
    except (OSError, ValueError):
        return None
    d = [y - x for x, y in zip(a, b)]
    total = sum(d)
    if total <= 0:
        return None
    idle = d[3] + d[4] + (d[7] if len(d) > 7 else 0)  # idle, iowait, steal
    return (total - idle) / total * (os.cpu_count() or 1)


def busy_cores(threads: int, load: float | None = None, cores: int | None = None) -> str | None:
    """A warning when this run's torch threads (`threads`, 0: one per core) and the work already
    on the machine (`load` busy cores; default: `cpu_busy`, else the 1-minute load average),
    read before the run starts working, come to more than its cores, else None.
    Oversubscribed cores slow every job several-fold (docs/training.md, "Several jobs on one
    machine")."""
    cores = cores or os.cpu_count() or 1
    if load is None:
        load = cpu_busy()
    if load is None:
        try:
            load = os.getloadavg()[0]
        except (AttributeError, OSError):  # not on every platform
            return None
    want = threads if threads > 0 else cores
    if load + want <= cores + 0.5:
        return None
    return (f"the machine's cores are already {load:.1f} of {cores} busy and this run adds {want} torch "
            f"threads: oversubscribed cores slow every job several-fold. Set threads = 1 and env_threads = 1 "
            f"for jobs side by side, or pause one (docs/training.md, \"Several jobs on one machine\")")


def choose_device(name: str) -> torch.device:
    """`auto`: cuda when available, else cpu."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


class Envs:
    """Builds the env of a stage: in process, or from the `remote` servers serving it."""

    def __init__(self, cfg: TrainConfig, remote: Sequence[str] | None, connect: Sequence[str] | None,
                 ranks: Ranks | None = None) -> None:
        self.cfg, self.remote, self.connect = cfg, list(remote or []), connect
        self.ranks = ranks or Ranks()
        self._served: dict[str, Any] = {}  # server id -> the Scenario it serves

    def build(self, scenario: Any, stage: int) -> Any:
        if not self.remote:
            # PERF: the env writes the grids in the form the encoders take (`grid_channels`).
            scenario = with_network_grids(scenario, self.cfg.learner.grid_target)
            envs, first = self.ranks.share(self.cfg.num_envs)
            return corral.VecEnv(scenario, envs, seed=self.cfg.seed + 101 * stage,
                                 threads=self.cfg.env_threads or None, first_env=first)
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
        # A data-parallel rank drives its own share of the servers (server k of all of them
        # resets with seed + k, as in one process).
        count, first = self.ranks.share(len(ids), "servers")
        env = RemoteVecEnv(ids[first:first + count], connect=self.connect, first_server=first)
        counts = self.ranks.gather_rows([env.num_envs])
        if len(set(counts)) > 1:
            env.close()
            raise ValueError(f"--remote: the ranks' servers serve {counts} envs; every rank needs the same number "
                             "(start the servers with equal --envs)")
        return env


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


class Trainer:
    """One run of `corral train` (the module docs): `run()` is the loop, each of its steps a
    method (`advance`, `iterate`, `checkpoint`, `finish`); every piece of run state is an
    attribute, set in `__init__` from the config or the checkpoint being resumed."""

    def __init__(self, cfg: TrainConfig, out: Path, resume: bool = False, progress: bool = True,
                 remote: Sequence[str] | None = None, connect: Sequence[str] | None = None,
                 probe_sim: bool = False) -> None:
        if cfg.threads > 0:
            torch.set_num_threads(cfg.threads)
        self.cfg, self.out = cfg, out
        self.device = choose_device(cfg.device)
        #: This process's data-parallel rank (rank 0 of 1 without torchrun).
        self.ranks = Ranks.join(self.device)
        self.progress = progress and self.ranks.lead
        self.mine = self.ranks.folder(out)
        self.mine.mkdir(parents=True, exist_ok=True)
        self.ckpt = out / "checkpoint.pt"
        payload = read_checkpoint(self.ckpt) if resume else None
        state = RunState() if payload is None else RunState.from_dict(payload["extra"], str(self.ckpt))
        #: Every session that wrote into the run (a resumed run lists each), newest last.
        self.sessions = list(state.provenance) + [provenance()]
        if payload is None and self.ranks.lead:
            (out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2) + "\n")
        self.cur = Curriculum(cfg.stages)
        self.record = RunRecord()
        self.update, self.env_steps = int(state.update), int(state.env_steps)
        self.wall_before, self.stage_wall = float(state.wall_time_s), float(state.stage_wall_s)
        self.stages_done: list[dict[str, Any]] = list(state.stages)
        self.stage_rows: deque[np.ndarray] = deque((np.asarray(r, np.float32) for r in state.stage_rows),
                                                   maxlen=STAGE_WINDOW)
        if payload is not None:
            self.cur.load_state_dict(state.curriculum)
            self.record.load_state_dict(state.record)
        self.envs = Envs(cfg, remote, connect, self.ranks)
        self.scenario = corral.load_scenario(cfg.scenario, **self.cur.overrides(cfg.overrides))
        self.env = self.envs.build(self.scenario, self.cur.index)
        self.spec = Spec.parse(self.env.spec)
        # A run whose `[policies]` script a kind has no self-play pool, whatever `[selfplay]`
        # it inherits: the scripted kinds play as configured in every stage.
        scripted_run = any(not isinstance(p, LearnPolicy) for p in cfg.policies.values())
        if cfg.selfplay is not None and scripted_run and self.progress:
            print(f"[train] [policies] script {sorted(cfg.policies)}: no self-play pool ([selfplay] ignored)",
                  file=sys.stderr)
        self.sp = None if cfg.selfplay is None or scripted_run else SelfPlay(cfg.selfplay, self.spec.kind_team,
                                                                            self.mine / "selfplay", cfg.seed)
        if self.sp is not None:
            self.sp.metric_names = list(self.spec.metrics)
            self.sp.defer = self.ranks.world > 1
            if payload is not None:
                self.sp.load_state_dict(state.selfplay)
        #: The critic and value normaliser of a team the learner drops (the runners at a
        #: freeze), kept for the stage in which it learns again (`per-level` self-play).
        self.parked: dict[str, Any] = dict(state.parked)
        self.actions = ActionLog(self.mine / "actions.bin")
        self.enc = dict(cfg.learner.encoder_kwargs())
        self.begin_level()
        if payload is None:
            self._start()
        else:
            self._resume(payload, state)
        self.key = self.opponents()
        self.log = ScalarLog(out, purge_step=self.env_steps if payload is not None else None) if self.ranks.lead \
            else NullLog()
        self.bar = Progress(cfg.total_steps, self.env_steps, cfg.print_every_s, self.progress)
        if self.progress and self.device.type == "cpu" and (busy := busy_cores(cfg.threads)):
            print(f"[train] warning: {busy}", file=sys.stderr)
        #: Whether this session probes the simulator at its start and end (`probe_sim`).
        self.probe_sim = probe_sim and self.ranks.lead
        if self.probe_sim:
            #: The run's scenario with the config's overrides and none of a stage's: the same in
            #: every session, so the probes of the simulator compare.
            self.probe_scenario = corral.load_scenario(cfg.scenario, **cfg.overrides)
            self.sessions[-1]["sim_probe"] = {**SIM_PROBE, "scenario": self.probe_scenario.id,
                                              "start": self.sim_probe("start"), "end": None}
        self.perf = Throughput(epochs=self.learner_cfg().epochs)
        self.t_start = self.stage_t0 = time.monotonic()
        self.checkpoints = 0
        self.first_update = self.update

    def sim_probe(self, when: str) -> float:
        """The simulator alone on this host (`corral.learner.bench.sim_probe`: the Rust loop on one
        thread, `SIM_PROBE`'s envs and steps of `probe_scenario`), printed and returned: the
        machine's speed beside the run's, for a figure compared across machines or sessions."""
        from corral.learner.bench import sim_probe

        sps = sim_probe(self.probe_scenario, seed=self.cfg.seed, envs=SIM_PROBE["envs"], steps=SIM_PROBE["steps"])
        if self.progress:
            print(f"[train] simulator probe ({when} of this session): {sps:,.0f} env-steps/s "
                  f"({SIM_PROBE['envs']} envs, 1 thread)", file=sys.stderr)
        return sps

    def _start(self) -> None:
        """A new run: the learner (warm-started from `init`), the pool's first snapshots, the
        collector and the envs' first reset."""
        cfg = self.cfg
        if cfg.learner.runner_velocity and not self.scenario.to_dict()["comms"]["runner_velocity"]:
            raise ValueError('learner.runner_velocity reads the runner entries\' velocity, which this scenario does not '
                             'report: add the override "comms.runner_velocity" = true')
        warm = self.warm_state if cfg.init else None
        init = None
        if self.sp is not None:
            init = PocaLearner(self.spec, self.learner_cfg(), seed=cfg.seed, device=self.device)
            if warm is not None:
                _warm_start(init, warm, cfg.init, quiet=not self.progress)
            self.sp.maybe_snapshot(0, init.actors, force=True)
        self.learner = PocaLearner(self.spec, self.learner_cfg(), seed=cfg.seed, device=self.device,
                                   teams=self.teams_for(self.spec, 0))
        if init is not None:
            carry_over(init, self.learner)
        elif warm is not None:
            _warm_start(self.learner, warm, cfg.init, quiet=not self.progress)
        if cfg.init_optimizer:
            self._warm_adam()
        self.own(self.learner, cfg.seed)
        self.collector_seed = cfg.seed
        self.collector = self.make_collector(self.env, self.learner, self.spec, self.collector_seed)
        self.collector.reset(seed=env_seed(cfg.seed, self.update))

    def _resume(self, payload: Mapping[str, Any], state: RunState) -> None:
        """A resumed run: the learner and collector of the checkpoint, the envs brought back
        by replaying the logged actions."""
        self.learner = PocaLearner(self.spec, self.learner_cfg(), seed=self.cfg.seed, device=self.device,
                                   teams=payload["learner"]["teams"])
        self.learner.load_state_dict(payload["learner"])
        self.learner.attach(self.ranks.reducer)
        self.collector_seed = int(state.collector_seed)
        self.collector = self.make_collector(self.env, self.learner, self.spec, self.collector_seed)
        collector, actions = payload["collector"], state.actions
        if not self.ranks.lead:
            mine = self.ranks.load_state(self.out, self.update)
            self.learner.sample_generator.set_state(mine["sample_generator"])
            collector, actions = mine["collector"], mine["actions"]
        self.collector.load_state_dict(collector)
        obs, info = self.actions.replay(self.env, actions)
        self.collector.adopt(obs, info["alive"], info.get("global_state"))

    def own(self, learner: PocaLearner, seed: int) -> None:
        """Makes a new learner this rank's: the data-parallel collectives, and on ranks
        other than 0 an action-sampling stream of their own."""
        learner.attach(self.ranks.reducer)
        if not self.ranks.lead:
            learner.sample_generator.manual_seed(self.ranks.seed(seed + 1))

    # ------------------------------------------------------------------ the current stage

    def learner_cfg(self) -> Any:
        """The run's learner config with the current stage's optimisation overrides."""
        stage = self.cur.stage
        return replace(self.cfg.learner, **stage.learner) if stage.learner else self.cfg.learner

    def policies(self) -> dict[str, Any]:
        """The run's policies with the current stage's on top."""
        return {**self.cfg.policies, **self.cur.stage.policies}

    def pooled(self) -> bool:
        """Whether the self-play pool plays this stage (a stage with its own policies, such
        as scripted runners before self-play, runs without it; a run with scripted
        `[policies]` has no pool)."""
        return self.sp is not None and not self.cur.stage.policies

    def teams_for(self, spec: Spec, step: int) -> list[str]:
        """The teams the learner trains at env step `step`."""
        if not self.pooled():
            return trained_teams(spec, self.policies())
        return [t for t in self.sp.learning(step) if t in team_layouts(spec)]

    def make_collector(self, env: Any, learner: PocaLearner, spec: Spec, seed: int) -> Collector:
        """The collector of this stage: the learner's kinds, the configured and pool opponents
        (with the stage's `mix`), the stage's teacher, the action log and the episode hooks."""
        cfg, stage = self.cfg, self.cur.stage
        seed = self.ranks.seed(seed)
        sources = build_sources(spec, self.policies(), seed, self.device)
        hooks: list[Any] = []
        if self.pooled():
            frozen = self.sp.build_sources(spec, self.env_steps, env.num_envs, seed, self.device, cfg.learner.hidden,
                                           cfg.learner.log_std_init, self.enc)
            sources.update(frozen)
            hooks.append(self.sp.observe)
        sources = {k: v for k, v in sources.items() if k not in learner.kinds}
        mix = {k: p for k, p in stage.mix.items() if k in spec.kinds}
        if mix:
            learned = sorted(set(mix) & set(learner.kinds))
            if learned:
                raise ValueError(f"curriculum stage {stage.name!r}: mix {learned} while they learn; "
                                 "mix replaces opponents only (after the self-play freeze, or scripted kinds)")
            alts = build_sources(spec, mix, seed + 7777, self.device)
            mixed = MixedSource({k: sources[k] for k in mix}, alts, stage.mix_share, env.num_envs, seed + 7778)
            sources.update({k: mixed for k in mix})
            hooks = [WithoutAlt(mixed, h) for h in hooks] + [mixed.observe_reset]
        teacher = None
        if stage.teacher is not None:
            teacher = ScriptedTeacher(stage.teacher, env, list(learner.kinds), seed + 9001)
        return Collector(EpisodeHooks(LoggedEnv(env, self.actions), hooks), learner, cfg.num_steps, sources, teacher)

    def imitation_weight(self) -> float:
        """The current stage's teacher weight at this point of the stage (0 without one)."""
        cur = self.cur
        tc = cur.stage.teacher
        if tc is None:
            return 0.0
        length = cur.stage.steps if cur.stage.steps is not None else self.cfg.total_steps - cur.stage_start
        return tc.weight_at((self.env_steps - cur.stage_start) / max(length, 1))

    def opponents(self) -> tuple[Any, ...]:
        """The pool's opponent snapshot ids of both sides now (a change rebuilds the collector)."""
        if not self.pooled():
            return ()
        return tuple((s, tuple(self.sp.opponent_ids(s, self.env_steps))) for s in ("catching", "runner"))

    def _warm_adam(self) -> None:
        """`init_optimizer`: the Adam state of `cfg.init`'s parameters that this run's
        learner shares (`carry_adam`); an error if it shares none."""
        from corral.learner.checkpoint import learner_from_state

        try:
            src = learner_from_state(self.warm_state, self.spec, self.device, where=self.cfg.init)  # read once, with the weights
        except (KeyError, RuntimeError, ValueError) as e:
            raise ValueError(f"init {self.cfg.init}: init_optimizer cannot restore its optimiser ({e})") from None
        count = carry_adam(src, self.learner)
        if not count:
            raise ValueError(f"init {self.cfg.init}: init_optimizer found no Adam state for this run's parameters "
                             "(a checkpoint saved before its first update, or other teams)")
        if self.progress:
            print(f"[train] init_optimizer: Adam state of {count} parameters from {self.cfg.init}", file=sys.stderr)

    @functools.cached_property
    def warm_state(self) -> Mapping[str, Any]:
        """The learner state of `cfg.init`, read once."""
        return read_checkpoint(self.cfg.init)["learner"]

    def begin_level(self) -> None:
        """Tells the pool which curriculum level this stage is (`per-level` self-play)."""
        if self.pooled():
            cur = self.cur
            self.sp.begin_level(cur.index, cur.stage.name, cur.stage_start, cur.stage.runner_steps)

    def rejoin(self, old: PocaLearner, new: PocaLearner) -> None:
        """Parks the critics and value normalisers of the teams `new` drops; gives the teams
        it takes up again theirs back."""
        dropped = [team for team in old.teams if team not in new.teams]
        st = old.state_dict() if dropped else {}
        for team in dropped:
            self.parked[team] = {"critics": {k: v for k, v in st["critics"].items() if k.startswith(f"{team}.")},
                                 "value_norm": {k: v for k, v in st["value_norm"].items() if k == team}}
        for team in new.teams:
            if team not in old.teams and team in self.parked:
                got = self.parked.pop(team)
                mine = new.critics.state_dict()
                new.critics.load_state_dict({**mine, **{k: v for k, v in got["critics"].items()
                                                        if k in mine and mine[k].shape == v.shape}})
                for k, v in got["value_norm"].items():
                    new.value_norm[k].load_state_dict(v)

    def stage_record(self, end: int) -> dict[str, Any]:
        """The current stage's row of `summary.json["stages"]`, the stage ending at `end`."""
        cur, sp = self.cur, self.sp
        wall = self.stage_wall + time.monotonic() - self.stage_t0
        rec = {"name": cur.stage.name, "index": cur.index, "start_step": cur.stage_start, "steps": end - cur.stage_start,
               "wall_time_s": wall, "sps": (end - cur.stage_start) / wall if wall > 0 else None,
               "scenario": self.scenario.id, "overrides": cur.overrides(self.cfg.overrides),
               "final_train_metrics": stage_metrics(list(self.stage_rows), list(self.spec.metrics)),
               "episodes_in_window": len(self.stage_rows), "checkpoint": f"stages/stage-{cur.index}.pt"}
        if sp is not None:
            rec["elo"] = dict(sp.live_elo)
            rec["pool_elo"] = {s: [x.elo for x in p.snapshots] for s, p in sp.pools.items()}
        return rec

    def eval_sources(self) -> dict[str, Any]:
        """Deterministic policies of the learned kinds, and the pool's current opponents."""
        sources: dict[str, Any] = {kind: self.learner.snapshot(kind, deterministic=True) for kind in self.learner.actors}
        if self.pooled():
            for kind, src in self.sp.sources.items():
                sources.setdefault(kind, ActorPolicy(src.policies[kind][0].actor, self.device, True))
        return sources

    def checkpoint(self, path: Path | None = None) -> None:
        """Writes the run's state to `path`: `checkpoint.pt` (the default: what `--resume`
        continues), or a stage's end, `stages/stage-<index>.pt`, the team as that stage left
        it (learner, counters and config: for `corral eval --team learned:...`, not for
        resuming)."""
        sp = self.sp
        now = time.monotonic()
        state = RunState(update=self.update, env_steps=self.env_steps,
                         wall_time_s=self.wall_before + now - self.t_start, stage_wall_s=self.stage_wall + now - self.stage_t0,
                         config=self.cfg.to_dict(), curriculum=self.cur.state_dict(), stages=self.stages_done,
                         record=self.record.state_dict(), stage_rows=[r.tolist() for r in self.stage_rows],
                         collector_seed=self.collector_seed, actions=self.actions.state_dict(),
                         selfplay=None if sp is None else sp.state_dict(), parked=self.parked,
                         provenance=self.sessions).to_dict()
        if path is not None and path != self.ckpt:
            if self.ranks.lead:
                save_checkpoint(path, self.learner, None, state)
            return
        if not self.ranks.lead:
            self.ranks.save_state(self.out, self.update, {
                "collector": self.collector.state_dict(), "actions": self.actions.state_dict(),
                "sample_generator": self.learner.sample_generator.get_state()})
        self.ranks.barrier()
        if self.ranks.lead:
            save_checkpoint(self.ckpt, self.learner, self.collector, state)
        self.ranks.barrier()
        if not self.ranks.lead:
            self.ranks.prune_states(self.out, self.update)
        if sp is not None:
            sp.prune_files()
        self.log.flush()

    # ------------------------------------------------------------------ the loop

    def advance(self) -> None:
        """Before a rollout: the next stage when this one is done (its end kept), the
        runners' freeze when due, a learner of the teams that train now (carrying over what
        stays), a collector for a new learner, stage or opponent set."""
        cfg, cur, sp = self.cfg, self.cur, self.sp
        stage_changed = cur.due(self.env_steps)
        if stage_changed:
            self.checkpoint(self.out / "stages" / f"stage-{cur.index}.pt")
            self.stages_done.append(self.stage_record(self.env_steps))
            cur.advance(self.env_steps)
            self.stage_rows.clear()
            self.stage_wall, self.stage_t0 = 0.0, time.monotonic()
            self.scenario = corral.load_scenario(cfg.scenario, **cur.overrides(cfg.overrides))
            self.env = self.envs.build(self.scenario, cur.index)
            self.spec = Spec.parse(self.env.spec)
            self.bar.note(f"step {self.env_steps}: curriculum stage {cur.index} ({cur.stage.name})")
            self.begin_level()
        if self.pooled() and sp.freeze_due(self.env_steps):
            sp.maybe_snapshot(self.env_steps, {k: a for k, a in self.learner.actors.items()
                                               if self.spec.kind_team[k] == "runner"}, force=True)
            row = sp.freeze(self.env_steps)
            level = "" if row is None else (f" (stage {row['stage']} level: runner Elo {row['runner_elo']:.0f}, "
                                            f"catching win rate {row['catching_win_rate'] or 0:.2f})")
            self.bar.note(f"step {self.env_steps}: runners frozen{level}")
        teams = self.teams_for(self.spec, self.env_steps)
        if stage_changed or teams != list(self.learner.teams):
            old = self.learner
            self.learner = PocaLearner(self.spec, self.learner_cfg(), seed=cfg.seed + self.update, device=self.device,
                                       teams=teams)
            self.own(self.learner, cfg.seed + self.update)
            copied = carry_over(old, self.learner)
            if cfg.init:
                # Kinds new to the learner (observers joining, …) start from the init
                # checkpoint too; what carried over from the last stage stays.
                self.learner.load_weights(self.warm_state, partial=True, skip=set(copied), norms=False)
            if sp is not None:
                sp.load_latest(self.learner, old)
                self.rejoin(old, self.learner)
        new_key = self.opponents()
        if stage_changed or new_key != self.key or self.collector.learner is not self.learner:
            latest = None if stage_changed else self.collector.latest()
            self.collector_seed = cfg.seed + self.update
            self.collector = self.make_collector(self.env, self.learner, self.spec, self.collector_seed)
            if latest is None:
                self.collector.reset(seed=env_seed(cfg.seed, self.update))
            else:
                self.collector.adopt(*latest)
            self.key = new_key

    def iterate(self) -> None:
        """One update: collect a rollout, update on it, log, checkpoint when due."""
        cfg, sp, learner = self.cfg, self.sp, self.learner
        t0 = time.monotonic()
        buf = self.collector.collect()
        t1 = time.monotonic()
        learner.imitation_weight = self.imitation_weight()
        stats = learner.update(buf)
        if self.cur.stage.teacher is not None:
            stats["imitation_weight"] = learner.imitation_weight
        t2 = time.monotonic()
        roll = self.collector.pop_stats()
        batch = self.env.num_envs * cfg.num_steps * self.ranks.world
        if self.ranks.world > 1:
            # Every rank decides from every rank's episodes (curriculum, self-play, logs).
            roll.episode_metrics = self.ranks.gather_rows(roll.episode_metrics)
            if sp is not None:
                sp.settle(self.ranks.gather_rows(sp.take_pending()))
        self.update += 1
        self.env_steps += batch
        self.perf.add(batch, t1 - t0, t2 - t1)
        # log
        self.stage_rows.extend(roll.episode_metrics)
        self.cur.observe(roll.episode_metrics, self.spec.metrics)
        self.record.log_update(self.log, self.env_steps, stats, roll, self.spec.metrics, self.spec.reward_terms, batch,
                               learner.config.epochs, t1 - t0, t2 - t1)
        self.log.add("curriculum/stage", float(self.cur.index), self.env_steps)
        if self.pooled():
            sp.maybe_snapshot(self.env_steps, learner.actors)
        if sp is not None:
            for k, v in sp.scalars().items():
                self.log.add(k, v, self.env_steps)
        self.bar.update(batch, self.env_steps, cfg.total_steps, f"stage {self.cur.index} upd {self.update} catch "
                        f"{self.record.last('catch_steps'):.1f} sps {batch / max(t2 - t0, 1e-9):.0f}")
        # checkpoint
        if self.update % cfg.checkpoint_every == 0:
            if self.actions.steps * self.env.num_envs >= cfg.replay_limit:
                self.collector.reset(seed=env_seed(cfg.seed, self.update))
            self.checkpoint()
            self.checkpoints += 1
            if cfg.record_every and self.checkpoints % cfg.record_every == 0 and self.ranks.lead:
                path = self.out / "recordings" / f"step-{self.env_steps:09d}.mcap"
                record_episode(replace(cfg, policies=self.policies()), self.scenario, self.eval_sources(), self.device, path)
                self.bar.note(f"step {self.env_steps}: recorded an evaluation episode to {path}")

    def run(self) -> dict[str, Any]:
        """Trains to `total_steps` (advance → collect → update → log → checkpoint), then
        `finish`; returns the summary (rank 0's; an empty dict on the other ranks)."""
        self.log.add("curriculum/stage", float(self.cur.index), self.env_steps)
        try:
            while self.env_steps < self.cfg.total_steps:
                self.advance()
                self.iterate()
            self.checkpoint()
            self.checkpoint(self.out / "stages" / f"stage-{self.cur.index}.pt")
        finally:
            self.bar.close()
            self.log.close()
            self.actions.close()
        try:
            return self.finish() if self.ranks.lead else {}
        finally:
            self.ranks.close()

    def finish(self) -> dict[str, Any]:
        """The final evaluation, the PNGs, π_r^T's export and `summary.json`."""
        cfg, sp = self.cfg, self.sp
        session_s = time.monotonic() - self.t_start
        if self.probe_sim:  # before the evaluation and plots: right after the session's training
            self.sessions[-1]["sim_probe"]["end"] = self.sim_probe("end")
        stages = self.stages_done + [self.stage_record(self.env_steps)]
        sources = self.eval_sources()
        result = final_evaluation(replace(cfg, policies=self.policies()), self.scenario, sources, self.device, record=0)
        files = plots(self.out, self.scenario, self.env.spec, result, self.record.curves, stages)
        if sp is not None and sp.frozen_runner is not None:
            from .export import export_frozen_runners

            files.append(str(export_frozen_runners(self.out)))
        return write_summary(self.out, {
            "scenario": self.scenario.id, "env_steps": self.env_steps, "updates": self.update,
            "wall_time_s": self.wall_before + session_s, **self.perf.figures(session_s), "device": str(self.device),
            "torch_threads": torch.get_num_threads(), "ranks": self.ranks.world,
            "collective_s_per_update": self.ranks.collective_seconds() / max(self.update - self.first_update, 1),
            "teams_trained": list(self.learner.teams), "stages": stages,
            "eval_episodes": int(result["metrics"].shape[0]),
            "final_metrics": summarize(result["metrics"], result["metric_names"]),
            "train_catch_steps_last": self.record.last("catch_steps"),
            "selfplay": None if sp is None else sp.summary(), "files": files, "config": cfg.to_dict(),
            "provenance": self.sessions,
        })


def train(
    cfg: TrainConfig,
    out: Path,
    resume: bool = False,
    progress: bool = True,
    remote: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    probe_sim: bool = False,
) -> dict[str, Any]:
    """Runs (or resumes) a training run into `out`; returns the summary dict. `probe_sim`: time
    the simulator alone at the session's start and end (`Trainer.sim_probe`), recorded in the
    session's provenance entry as `sim_probe`."""
    return Trainer(cfg, out, resume, progress, remote, connect, probe_sim).run()
