"""What a study reports: per-team statistics, Welch and paired t-tests, the markdown table, the
outputs on disk and the merge of stored reports."""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from .config import METRIC_COLUMNS, StudyConfig, team_label


def _team_summary(rows: list[dict[str, Any]], horizons: list[int]) -> dict[str, Any]:
    out = {}
    for h in horizons:
        v = np.array([r["catch_steps"][str(h)] for r in rows], dtype=np.float64)
        out[str(h)] = {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if len(v) > 1 else float("nan"),
                       "n": int(len(v)), "values": [int(x) for x in v]}
    return out


def compare(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    """Welch's and the paired t-test of ``a`` against ``b`` (same seeds), two-tailed."""
    from scipy import stats

    out: dict[str, Any] = {"mean_diff": float(a.mean() - b.mean())}
    with np.errstate(all="ignore"):
        w = stats.ttest_ind(a, b, equal_var=False)
        va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
        df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1)) if va + vb > 0 else float("nan")
        p = stats.ttest_rel(a, b)
    out["welch"] = {"t": float(w.statistic), "df": float(df), "p": float(w.pvalue)}
    out["paired"] = {"t": float(p.statistic), "df": int(len(a) - 1), "p": float(p.pvalue)}
    return out


def summarize(cfg: StudyConfig, results: list[dict[str, Any]], seconds: float) -> dict[str, Any]:
    """The report: per team and horizon statistics, pairwise tests, S2M2 re-plan stats."""
    by_team = {team_label(t): sorted((r for r in results if r["team"] == t), key=lambda r: r["index"])
               for t in cfg.teams}
    teams = {}
    for t, rows in by_team.items():
        entry: dict[str, Any] = {"horizons": _team_summary(rows, cfg.horizons),
                                 "seconds": float(sum(r["seconds"] for r in rows))}
        replans = [s for r in rows for s in r.get("replans", [])]
        if replans:
            from corral.baselines.s2m2.catching import summarize_replans

            entry["replans"] = summarize_replans(replans)
        metrics = [r["metrics"] for r in rows if r["metrics"]]
        if metrics:
            entry["metrics_mean"] = {k: _finite_mean([m[k] for m in metrics]) for k in metrics[0]}
            entry["metrics"] = {k: finite_stats([m[k] for m in metrics]) for k in metrics[0]}
        rewards = [r["rewards"] for r in rows if r.get("rewards")]
        if rewards:
            entry["rewards"] = {k: {**finite_stats([x[k] for x in rewards]), "values": [x[k] for x in rewards]}
                                for k in rewards[0]}
        teams[t] = entry
    tests = {}
    for a, b in itertools.combinations(list(teams), 2):
        tests[f"{a} vs {b}"] = {
            str(h): compare(np.array(teams[a]["horizons"][str(h)]["values"], float),
                            np.array(teams[b]["horizons"][str(h)]["values"], float))
            for h in cfg.horizons
        }
    return {"config": asdict(cfg), "seconds": seconds, "teams": teams, "tests": tests}


def finite_stats(values: list[float]) -> dict[str, Any]:
    """Mean, SD (ddof 1) and n of the finite values (None where too few)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return {"mean": float(v.mean()) if v.size else None, "sd": float(v.std(ddof=1)) if v.size > 1 else None,
            "n": int(v.size)}


def _finite_mean(values: list[float]) -> float:
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else float("nan")


def markdown(report: Mapping[str, Any]) -> str:
    """The results table (mean (SD) catch steps per team and horizon) and the tests."""
    cfg = report["config"]
    hs = [str(h) for h in cfg["horizons"]]
    mixed = cfg["observability"] == "mixed"
    seeing = "each team's observability in brackets" if mixed else f"{cfg['observability']} observability"
    lines = [f"Catch steps (mean (SD), n = {cfg['episodes']} seeds) on `{Path(cfg['scenario']).name}` against "
             f"`{cfg['runners']}` runners, {seeing}:", "",
             "| team | " + " | ".join(f"{h} steps" for h in hs) + " |",
             "|---|" + "---:|" * len(hs)]
    for t, entry in report["teams"].items():
        cells = [f"{entry['horizons'][h]['mean']:.1f} ({entry['horizons'][h]['sd']:.1f})" for h in hs]
        name = f"{t} ({entry['observability']})" if mixed else t
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    if report["tests"]:
        lines += ["", f"Two-tailed t-tests at {hs[-1]} steps (Welch; paired on the seeds):", "",
                  "| comparison | difference | Welch t (df) | p | paired t (df) | p |", "|---|---:|---:|---:|---:|---:|"]
        for name, per_h in report["tests"].items():
            r = per_h[hs[-1]]
            lines.append(f"| {name} | {r['mean_diff']:.1f} | {r['welch']['t']:.2f} ({r['welch']['df']:.1f}) | "
                         f"{_p(r['welch']['p'])} | {r['paired']['t']:.2f} ({r['paired']['df']}) | {_p(r['paired']['p'])} |")
    shown = [m for m in METRIC_COLUMNS if any(m in e.get("metrics", {}) for e in report["teams"].values())]
    if shown:
        lines += ["", "Episode metrics (mean (SD) over the episodes; rates are fractions of episodes or of time):", "",
                  "| team | " + " | ".join(shown) + " |", "|---|" + "---:|" * len(shown)]
        for t, entry in report["teams"].items():
            ms = entry.get("metrics", {})
            cells = [f"{ms[m]['mean']:.3f} ({ms[m]['sd']:.3f})" if m in ms and ms[m]["mean"] is not None
                     and ms[m]["sd"] is not None else "n/a" for m in shown]
            lines.append(f"| {t} | " + " | ".join(cells) + " |")
    lines += _reward_table(report)
    for t, entry in report["teams"].items():
        for kind, s in entry.get("replans", {}).items():
            lines.append("")
            lines.append(f"{t} {kind} re-plans: {s['replans']}, median {s['median_s'] * 1000:.0f} ms, "
                         f"p90 {s['p90_s'] * 1000:.0f} ms, max {s['max_s'] * 1000:.0f} ms, fallback rate "
                         f"{s['fallback_rate']:.3f} {s['fallbacks']}")
    return "\n".join(lines) + "\n"


def _reward_table(report: Mapping[str, Any]) -> list[str]:
    """The catching team's reward per episode by term (the scenario's, i.e. the paper's
    reward at its weights; the terms no team gets left out), what the learner maximises
    where catch steps are what the table above counts."""
    teams = {t: e["rewards"] for t, e in report["teams"].items() if e.get("rewards")}
    if not teams:
        return []
    terms = [k for k in next(iter(teams.values())) if k == "total"
             or any(abs(r[k]["mean"] or 0.0) > 0.0 for r in teams.values() if k in r)]
    terms = [k for k in terms if k != "total"] + ["total"]
    lines = ["", "The catching team's reward per episode by term (mean (SD); the scenario's weights):", "",
             "| team | " + " | ".join(terms) + " |", "|---|" + "---:|" * len(terms)]
    for t, r in teams.items():
        cells = [f"{r[k]['mean']:.1f} ({r[k]['sd']:.1f})" if k in r and r[k]["mean"] is not None
                 and r[k]["sd"] is not None else "n/a" for k in terms]
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    return lines


def _p(p: float) -> str:
    if not math.isfinite(p):
        return "n/a"
    return "< 0.001" if p < 1e-3 else f"{p:.3f}"


def write_outputs(report: Mapping[str, Any], out: Path) -> None:
    """``eval.json``, ``table.md`` and ``bridging.png`` in ``out``."""
    from corral.learner.evaluation import json_safe

    from .plots import bridging_plot

    from corral.provenance import provenance

    out.mkdir(parents=True, exist_ok=True)
    if "provenance" not in report:
        report = {**report, "provenance": provenance()}
    (out / "eval.json").write_text(json.dumps(json_safe(report), indent=1, allow_nan=False))
    (out / "table.md").write_text(markdown(report))
    bridging_plot(report, out / "bridging.png")


#: Config fields two reports must share to be merged: the same episodes, scored alike.
#: `batched` is not one of them: a study's episode i is the same played batched or alone
#: (per-env streams; `test_a_batched_study_of_8_episodes_is_the_first_8_of_one_of_32_and_the_per_episode_study`).
MERGE_KEYS = ("scenario", "overrides", "runners", "episodes", "horizons", "observability", "seed")
#: Config fields a merged report may hold per row (`teams[t][key]`) where its reports differ:
#: batched or alone, the observability (with ``mixed_observability``), S2M2's options.
PER_ROW_KEYS = ("observability", "batched", "s2m2")


def merge_reports(reports: list[Mapping[str, Any]], mixed_observability: bool = False) -> dict[str, Any]:
    """One report from studies of different teams on the same episodes (e.g. S2M2 in one
    process, the learned teams in another): their teams side by side and the t-tests of
    every pair, recomputed from the per-episode values. Refuses reports whose episodes or
    scoring differ (naming the field).

    ``mixed_observability`` merges reports that differ in observability too, the paper's
    protocol (the scripted teams fully observing, the learned team on its sensors): episode
    i starts from the same state under either (the runner positions' source changes what
    the robots are told, not the layout or the streams;
    `test_reports_of_both_observabilities_merge_on_request_and_pair_the_same_episodes`), so
    the episodes still pair. Where reports differ in a `PER_ROW_KEYS` field every team records
    its own (``teams[t]["observability"]``, ...) and the merged config's is ``"mixed"``."""
    if len(reports) < 2:
        raise ValueError("--merge needs at least two eval.json reports")
    base = reports[0]["config"]
    keys = [k for k in MERGE_KEYS if not (mixed_observability and k == "observability")]
    for r in reports[1:]:
        for key in keys:
            if r["config"].get(key) != base.get(key):
                hint = " (--mixed-observability merges studies of both)" if key == "observability" else ""
                raise ValueError(f"cannot merge: the reports differ in {key} ({base.get(key)!r} vs "
                                 f"{r['config'].get(key)!r}){hint}")
    teams: dict[str, Any] = {}
    for r in reports:
        for t, entry in r["teams"].items():
            if t in teams:
                raise ValueError(f"cannot merge: team {t!r} is in two reports (name the rows apart: --team NAME=TEAM)")
            teams[t] = entry
    # The teams as given (`NAME=TEAM` where named), so that a merged row re-plays (`corral repro`).
    cfg = dict(base, teams=[t for r in reports for t in r["config"]["teams"]])
    # How each row was played, where the reports differ in it: every row keeps its own (a row
    # of a merged report says so itself) and the merged config says "mixed".
    for key in PER_ROW_KEYS:
        unset = False if key == "batched" else None  # reports older than the field
        played = {t: teams[t].get(key, r["config"].get(key, unset)) for r in reports for t in r["teams"]}
        if len({json.dumps(v, sort_keys=True) for v in played.values()}) > 1:
            teams = {t: dict(entry, **{key: played[t]}) for t, entry in teams.items()}
            if key != "s2m2":
                cfg[key] = "mixed"
    tests = {}
    for a, b in itertools.combinations(teams, 2):
        tests[f"{a} vs {b}"] = {
            str(h): compare(np.array(teams[a]["horizons"][str(h)]["values"], float),
                            np.array(teams[b]["horizons"][str(h)]["values"], float))
            for h in base["horizons"]
        }
    # Where each merged report came from, one entry per study played (a merged report brings
    # its list along, flat; a report written before provenance existed: None).
    provenance: list[Any] = []
    for r in reports:
        prov = r.get("provenance")
        provenance.extend(prov if isinstance(prov, list) else [prov])
    return {"config": cfg, "seconds": float(sum(r["seconds"] for r in reports)), "teams": teams, "tests": tests,
            "merged_from": sum(int(r.get("merged_from", 1)) for r in reports), "provenance": provenance}
