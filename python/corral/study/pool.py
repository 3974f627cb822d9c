"""`run_study`: every team on every episode, in this process, batched, or on a pool of worker
processes that end with their parent."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from .config import StudyConfig
from .episodes import run_batched, run_episode
from .stats import summarize, write_outputs


def _job(args: tuple[StudyConfig, str, int]) -> dict[str, Any]:
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    return run_episode(*args)


def _watch_parent(parent: int, every_s: float = 1.0) -> None:
    """Worker initializer: a daemon thread that ends this worker once its parent `parent` is
    gone (killed, even with SIGKILL), so no episode keeps running for a study nobody reads."""
    import os
    import threading

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(every_s)
        os._exit(1)

    threading.Thread(target=watch, name="corral-parent-watch", daemon=True).start()


def _stop_workers(pool: Any) -> None:
    """Cancels the queued episodes of `pool` and terminates its workers now (an interrupted
    study: Ctrl-C, SIGTERM, an episode that raised)."""
    # NOTE: `_processes` is the executor's map of worker processes (CPython 3.8+), the only
    # handle on them; `shutdown` clears it and lets running episodes finish.
    procs = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    for proc in procs:
        proc.join(timeout=5)


class _QuietProgress:
    """Progress without a bar (`--no-progress`): a line on stderr every `every_s` seconds
    and at the end, with done/total (`unit`: episodes, or the batch's steps of a batched
    study), elapsed time and an estimate of the time left."""

    def __init__(self, total: int, every_s: float = 60.0, out: Any = None, unit: str = "episodes") -> None:
        self.total, self.every_s, self.done, self.unit = total, every_s, 0, unit
        self.out = out if out is not None else sys.stderr
        self.t0 = self.last = time.perf_counter()

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.perf_counter()
        if now - self.last >= self.every_s or self.done >= self.total:
            self.last = now
            spent = now - self.t0
            left = spent / self.done * (self.total - self.done) if self.done else float("nan")
            print(f"eval: {self.done}/{self.total} {self.unit}, {spent / 60:.1f} min, ~{left / 60:.1f} min left",
                  file=self.out, flush=True)

    @property
    def n(self) -> int:
        """Done so far (as `tqdm.n`)."""
        return self.done

    def set_postfix_str(self, _text: str) -> None:
        pass

    def close(self) -> None:
        pass


def run_study(cfg: StudyConfig, progress: bool | str = True) -> dict[str, Any]:
    """Plays every team on every seed; returns the ``eval.json`` report (and writes the
    outputs when ``cfg.out`` is set). ``progress``: a bar (True), nothing (False) or
    ``"lines"``, a line on stderr every minute (``--no-progress``, for logs)."""
    cfg.check()
    jobs = [(cfg, team, i) for team in cfg.teams for i in range(cfg.episodes)]
    from tqdm import tqdm

    # A batched study counts the steps of each team's batch (all its episodes step together).
    horizon = max(cfg.horizons)
    total, unit = (len(cfg.teams) * horizon, "steps") if cfg.batched else (len(jobs), "episodes")
    if progress == "lines":
        bar: Any = _QuietProgress(total, unit=unit)
    else:
        bar = tqdm(total=total, desc="eval", unit="step" if cfg.batched else "ep", disable=not progress, file=sys.stderr)
    results: list[dict[str, Any]] = []
    t0 = time.perf_counter()
    try:
        if cfg.batched:
            for k, team in enumerate(cfg.teams):
                bar.set_postfix_str(team[:40])
                results.extend(run_batched(cfg, team, on_step=bar.update))
                bar.update((k + 1) * horizon - bar.n)  # a batch whose episodes all ended before the horizon
        elif cfg.workers == 1:
            for job in jobs:
                results.append(_job(job))
                bar.update()
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            pool = ProcessPoolExecutor(cfg.workers, mp_context=mp.get_context("spawn"),
                                       initializer=_watch_parent, initargs=(os.getpid(),))
            try:
                futures = [pool.submit(_job, job) for job in jobs]
                for f in as_completed(futures):
                    results.append(f.result())
                    bar.update()
            except BaseException:
                _stop_workers(pool)
                raise
            pool.shutdown()
    finally:
        bar.close()
    report = summarize(cfg, results, time.perf_counter() - t0)
    if cfg.out is not None:
        write_outputs(report, Path(cfg.out))
        replans = [dict(row, team=r["team"], episode=r["index"]) for r in sorted(results, key=lambda r: (r["team"], r["index"]))
                   for row in r.get("replans", [])]
        if replans:
            with open(Path(cfg.out) / "replans.jsonl", "w") as f:
                f.writelines(json.dumps(row) + "\n" for row in replans)
    return report
