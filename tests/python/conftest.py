"""Shared fixtures of the Python tests."""

import socket
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture
def one_torch_thread():
    """Torch intra-op threads at 1 for the test (the learner tests' numbers and speed)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def scenarios() -> Path:
    """The shipped scenario folder."""
    return SCENARIOS


@pytest.fixture(scope="session")
def server_bin() -> str:
    """The ``corral-server`` binary (``make test`` builds it before the Python tests run)."""
    from corral.bench import find_server

    try:
        return find_server()
    except RuntimeError as e:
        pytest.fail(str(e))


def write_tiny_config(folder: Path, name: str, total_steps: int, learner: str = "", overrides: str = "") -> Path:
    """`folder/<name>.toml`: a training config of seconds (2 catchers of `smoke-learn` against
    a half-speed flee runner, 25-step episodes, a 16-wide learner on one thread); `learner`
    adds `key = value, ...` to its learner table, `overrides` lines to its scenario overrides."""
    path = folder / f"{name}.toml"
    extra = f", {learner}" if learner else ""
    path.write_text(f'''scenario = "{SCENARIOS / 'smoke-learn.toml'}"
seed = 1
num_envs = 2
num_steps = 8
total_steps = {total_steps}
eval_episodes = 2
threads = 1
env_threads = 1
learner = {{ hidden = 16, embed = 16, heads = 2, epochs = 1, num_minibatches = 2{extra} }}

[overrides]
"episode.max_steps" = 25
{overrides}

[policies.runner]
policy = "flee"
speed = 0.5
''')
    return path


def free_port() -> int:
    """A TCP port on loopback that nothing listens on (now)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def start_server(server_bin):
    """``start(sid, scenario, envs, seed, extra)`` starts ``corral-server serve`` on a free
    loopback port and returns its endpoint; the servers are stopped after the test."""
    procs = []

    def start(sid, scenario="smoke-all", envs=3, seed=7, extra=()):
        endpoint = f"tcp/127.0.0.1:{free_port()}"
        cmd = [server_bin, "serve", "--scenario", str(SCENARIOS / f"{scenario}.toml"), "--envs", str(envs),
               "--id", sid, "--seed", str(seed), "--listen", endpoint, "--threads", "1", *extra]
        procs.append(subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        return endpoint

    yield start
    for p in procs:
        p.terminate()
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
