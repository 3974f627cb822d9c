""""No value" is NaN inside float arrays and None everywhere values are handed out as Python
objects (metric dicts, summaries, JSON), so that equal episodes compare equal."""

import json
import math

import numpy as np
import pytest

import corral
from conftest import SCENARIOS


def finished_episode_metrics(seed):
    env = corral.VecEnv(corral.Scenario.from_file(SCENARIOS / "smoke-all.toml", **{"episode.max_steps": 20}), 2, seed=seed)
    env.reset()
    while True:
        _, _, _, _, info = env.step(env.zero_actions())
        if info["episode_done"].all():
            return env.metric_names, np.array(info["metrics"])


def test_metrics_dict_uses_none_for_nan_and_keeps_numbers():
    names, rows = finished_episode_metrics(3)
    assert np.isnan(rows[0, names.index("success_step")]), "no success in 20 steps of zero actions"
    d = corral.metrics_dict(names, rows[0])
    assert d["success_step"] is None and d["success"] == 0.0
    assert d["episode_length"] == 20.0
    assert all(v is None or math.isfinite(v) for v in d.values())
    assert d == corral.metrics_dict(names, finished_episode_metrics(3)[1][0]), "same seed, equal dicts"
    json.dumps(d, allow_nan=False)


def test_metrics_dict_checks_the_row_length():
    with pytest.raises(ValueError, match="expected 2 values"):
        corral.metrics_dict(["a", "b"], [1.0])


def test_summaries_have_none_where_a_metric_has_too_few_values():
    from corral.learner.evaluation import summarize

    m = np.array([[1.0, np.nan, 2.0], [3.0, np.nan, np.nan]], np.float32)
    s = summarize(m, ["a", "b", "c"])
    assert s["a"] == {"mean": 2.0, "sd": pytest.approx(math.sqrt(2.0)), "n": 2}
    assert s["b"] == {"mean": None, "sd": None, "n": 0}
    assert s["c"] == {"mean": 2.0, "sd": None, "n": 1}
