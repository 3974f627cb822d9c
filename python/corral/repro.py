"""`corral repro EVAL_JSON --team NAME`: re-plays a stored study's episodes for one of its
teams with the code at hand and compares them with the stored per-episode values.

The study is re-created from the report's own `config` (scenario, overrides, runners,
horizons, observability, seed, batched or not, S2M2 options), so what was played is what is
re-played; `--episodes K` re-plays the first K. Every horizon of every episode must give
the stored catch steps exactly: the command prints one line per team and horizon (equal /
differing episodes, the largest difference) and exits 0 when every value is equal, 1
otherwise (naming the first differing episode), 2 on bad input. A report says where it came
from (`provenance`: commit, command, packages, machine), and this check says whether the
code at hand still plays it.

Examples (from the repository root):

    corral repro models/paper-sim/eval/flee.json --team greedy
    corral repro runs/paper-eval/eval.json --team greedy --episodes 20
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Mapping

from corral.study import StudyConfig, run_study, team_label
from corral.study.stats import PER_ROW_KEYS


def study_of(report: Mapping[str, Any], team: str, episodes: int | None) -> StudyConfig:
    """The `StudyConfig` of `report` narrowed to `team` (a row name) and its first
    `episodes` (all when None), without outputs, recordings or a live view."""
    cfg = dict(report["config"])
    fields = {f.name for f in dataclasses.fields(StudyConfig)}
    rows = {team_label(t): t for t in cfg.get("teams", [])}
    if team not in rows:
        raise ValueError(f"team {team!r} is not in the report; its teams are {sorted(rows)}")
    stored = int(cfg["episodes"])
    n = stored if episodes is None else int(episodes)
    if not 2 <= n <= stored:
        raise ValueError(f"--episodes must be in 2..{stored} (the report's episodes), got {n}")
    kept = {k: v for k, v in cfg.items() if k in fields}
    entry = report["teams"].get(team, {})
    for key in PER_ROW_KEYS:  # a merged report's row says how it was played
        if key in entry:
            kept[key] = entry[key]
    kept.update(teams=[rows[team]], episodes=n, out=None, trajectories=None, record=None, live=None, workers=1)
    return StudyConfig(**kept)


def compare_rows(stored: Mapping[str, Any], again: Mapping[str, Any], n: int) -> list[dict[str, Any]]:
    """Per horizon: episodes equal, the first differing one and the largest difference."""
    out = []
    for h, entry in stored["horizons"].items():
        a, b = entry["values"][:n], again["horizons"][h]["values"]
        diff = [i for i, (x, y) in enumerate(zip(a, b)) if x != y]
        out.append({"horizon": int(h), "episodes": n, "equal": n - len(diff), "first_differing": diff[0] if diff else None,
                    "max_abs_diff": max((abs(a[i] - b[i]) for i in diff), default=0.0)})
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="corral repro", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("report", help="eval.json of a `corral eval --team ...` study")
    p.add_argument("--team", required=True, help="the row to re-play (its name in the report)")
    p.add_argument("--episodes", type=int, help="re-play the first K episodes (default: all of the report's)")
    p.add_argument("--workers", type=int, default=1, help="parallel episode processes when not batched (default 1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    try:
        report = json.loads(Path(args.report).read_text())
        cfg = study_of(report, args.team, args.episodes)
        cfg.workers = max(1, args.workers)
        cfg.check()
    except (OSError, ValueError, KeyError, TypeError) as e:
        print(f"corral repro: error: {args.report}: {e}", file=sys.stderr)
        return 2
    again = run_study(cfg, progress="lines")
    rows = compare_rows(report["teams"][args.team], again["teams"][args.team], cfg.episodes)
    ok = all(r["first_differing"] is None for r in rows)
    if args.json:
        print(json.dumps({"report": args.report, "team": args.team, "equal": ok, "horizons": rows,
                          "stored_provenance": report.get("provenance")}))
    else:
        for r in rows:
            state = "equal" if r["first_differing"] is None else (
                f"DIFFERS from episode {r['first_differing']} (largest difference {r['max_abs_diff']:g})")
            print(f"{args.team} at {r['horizon']} steps: {r['equal']}/{r['episodes']} episodes equal: {state}")
        print("reproduced" if ok else "not reproduced: the code at hand plays other episodes than the report's "
              f"(stored provenance: {report.get('provenance') or 'none recorded'})")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
