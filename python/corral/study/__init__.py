"""The evaluation study (`corral eval --team ...`): several catching teams against one runner
team on the same seeds, catch steps counted cumulatively at several horizons of one long
episode per seed (so every horizon is paired across teams), Welch and paired t-tests, a
markdown table and the bridging plot (paper §IV-B4, Fig. 15).

Episode ``i`` is env ``i`` of the study's seed (``corral.VecEnv(seed=seed)``: its layout and
noise) with scripted policies drawing from env ``i``'s own streams
(`corral.learner.policies.EnvStreams`), so it is the same episode played alone (a one-env
``VecEnv(first_env=i)``, the per-episode mode, whatever ``--workers`` is) or side by side
with the others (``--batched``), in a batch of any size: rows of both modes merge. Teams: ``greedy``, ``pursuit``, ``s2m2``, ``random`` (scripted,
`corral.baselines`), ``learned:PATH`` (the catching-team policies of a checkpoint,
deterministic), ``untrained:PATH`` (the same networks with the weights that checkpoint's
run started from) and ``hybrid:PATH`` (that checkpoint's observers and communication
robots with scripted `pursuit` catchers: what the learned catchers add). Runners: ``flee``, ``walk``, ``frozen:PATH``.

Observability: ``full`` (default, as in the paper's study) gives every robot the runners'
true positions (``comms.runner_positions = "given"``) and lets the scripted teams read the
true state; ``sensors`` keeps the scenario's sensing and relay, and the scripted teams then
aim only at the runners their own kind's observations hold (positions of their own robots
and of the obstacles stay known).

Outputs in ``--out``: ``eval.json`` (config; per team and horizon mean, SD, n and every
episode's value; the tests; S2M2 re-plan statistics), ``table.md``, ``bridging.png`` and,
for S2M2, ``replans.jsonl`` (one line per re-plan: MILPs, binaries, solve seconds, PBS
nodes, fallback).
"""

from __future__ import annotations

from .config import CHECKPOINT_TEAMS, METRIC_COLUMNS, PAPER_HORIZONS, StudyConfig, team_label, team_spec
from .episodes import catch_flags, run_batched, run_episode, write_trajectory
from .pool import run_study
from .stats import MERGE_KEYS, compare, markdown, merge_reports, summarize, write_outputs
from .cli import parser, config_from_args, main

__all__ = [
    "StudyConfig",
    "METRIC_COLUMNS",
    "CHECKPOINT_TEAMS",
    "PAPER_HORIZONS",
    "team_label",
    "team_spec",
    "catch_flags",
    "run_episode",
    "run_batched",
    "run_study",
    "compare",
    "summarize",
    "markdown",
    "write_outputs",
    "merge_reports",
    "MERGE_KEYS",
    "parser",
    "config_from_args",
    "main",
    "write_trajectory",
]
