"""``corral replay FILE.mcap --out DIR``: the paper-style pictures of a recorded episode.

Reads a recording of ``corral eval --record``, ``VecEnv.record`` or ``corral-server record``
(protobuf messages, schemas in the file: decoded with ``mcap-protobuf-support``) and draws
one of its episodes:

* ``trajectories.png`` — every robot's path over the arena and its obstacles, start (○) and
  end (■) marked (Fig. 11);
* ``end_scene.png`` — the last step: robots, the catch radius around each catcher, each
  catcher's and observer's link to its nearest communication robot, green within the
  communication range C2 (Fig. 17);
* ``coverage.png`` — observer and communication-robot paths over the runners', and per step
  the share of catchers and observers within C2 of a communication robot and each observer's
  distance to its nearest runner (Figs. 19, 20);
* ``episode.gif`` — the episode, animated (every ``--stride``-th step);
* ``replay.json`` — what was drawn: steps, robots, the recorded episode metrics and the
  coverage recomputed from the positions.

Needs the ``replay`` extra (``pip install 'corral[replay]'``: mcap, mcap-protobuf-support,
matplotlib).
"""

from __future__ import annotations

import argparse
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

#: Colours of the robot kinds (the recorder's, see ``corral_record::kind_color``).
KIND_COLORS = {"catcher": "#1f77b4", "observer": "#2ca02c", "comm": "#9467bd", "runner": "#d62728"}
KIND_LABELS = {"catcher": "catchers", "observer": "observers", "comm": "communication robots", "runner": "runners"}


def kind_of(agent: str) -> str:
    """``catcher_0`` → ``catcher``."""
    return agent.rsplit("_", 1)[0]


@dataclass
class Episode:
    """One recorded episode: per step ``t`` the stamp (s) and every robot's ``(x, y)``."""

    scenario: dict[str, Any]
    index: int
    times: list[float] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)
    #: agent → ``(T, 2)`` positions (after `finish`).
    positions: dict[str, Any] = field(default_factory=dict)
    alive: dict[str, list[bool]] = field(default_factory=dict)
    #: Static obstacles of the episode: ``("box", cx, cy, w, h, yaw)`` or ``("disc", cx, cy, r)``.
    obstacles: list[tuple] = field(default_factory=list)
    #: agent → body radius (m), from the scene's primitives.
    radius: dict[str, float] = field(default_factory=dict)
    metrics: dict[str, float] | None = None

    @property
    def agents(self) -> list[str]:
        return list(self.positions)

    def of_kind(self, kind: str) -> list[str]:
        return [a for a in self.positions if kind_of(a) == kind]


def read_episode(path: Path, episode: int = 0) -> Episode:
    """Episode ``episode`` (0-based, in recording order) of the MCAP file ``path``."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        scenario: dict[str, Any] = {}
        for record in reader.iter_metadata():
            if record.name == "corral.v1.recording":
                scenario = tomllib.loads(record.metadata["scenario_toml"])
        if not scenario:
            raise ValueError(f"{path}: no corral.v1.recording metadata: not a Corral recording")
        ep = Episode(scenario=scenario, index=episode)
        # Frames are matched by log time: each step writes its scene, transforms and step info
        # at one stamp.
        frames: dict[int, dict[str, Any]] = {}
        wanted: set[int] = set()
        for _, channel, message, decoded in reader.iter_decoded_messages(
                topics=["/corral/v1/step", "/corral/v1/tf", "/corral/v1/scene", "/corral/v1/arena"],
                log_time_order=True):
            t = message.log_time
            if channel.topic == "/corral/v1/step":
                if decoded.episode == episode:
                    wanted.add(t)
                    frames.setdefault(t, {})["step"] = decoded
                elif decoded.episode > episode:
                    break
            elif channel.topic == "/corral/v1/tf":
                frames.setdefault(t, {})["tf"] = decoded
            elif channel.topic == "/corral/v1/scene":
                frames.setdefault(t, {})["scene"] = decoded
            elif channel.topic == "/corral/v1/arena":
                frames.setdefault(t, {})["arena"] = decoded
    stamps = sorted(wanted)
    if not stamps:
        raise ValueError(f"{path}: the recording has no episode {episode}")
    track: dict[str, list[tuple[float, float]]] = {}
    for t in stamps:
        fr = frames[t]
        if "tf" not in fr:
            raise ValueError(f"{path}: step at {t} ns has no transforms (a cut recording?)")
        step = fr["step"]
        ep.times.append(t * 1e-9)
        ep.steps.append(int(step.step))
        for tr in fr["tf"].transforms:
            track.setdefault(tr.child_frame_id, []).append((tr.translation.x, tr.translation.y))
        for flag in step.alive:
            ep.alive.setdefault(flag.name, []).append(bool(flag.value))
        if step.episode_done and step.metrics:
            ep.metrics = {m.name: float(m.value) for m in step.metrics}
        if "arena" in fr:
            ep.obstacles.clear()
            _read_scene(ep, fr["arena"])
        if not ep.radius and "scene" in fr:
            _read_scene(ep, fr["scene"])
    ep.positions = {a: np.asarray(p, dtype=float) for a, p in track.items()}
    return ep


def _read_scene(ep: Episode, scene: Any) -> None:
    """Obstacles (not the walls) and robot radii from a ``foxglove.SceneUpdate``."""
    width, height = ep.scenario["arena"]["width"], ep.scenario["arena"]["height"]
    for e in scene.entities:
        if e.id == "arena":
            for c in e.cubes:
                p, s = c.pose.position, c.size
                # The four walls run along the arena's sides; obstacles stand inside it.
                is_wall = (s.x >= width * 0.99) or (s.y >= height * 0.99)
                if not is_wall:
                    yaw = 2.0 * math.atan2(c.pose.orientation.z, c.pose.orientation.w)
                    ep.obstacles.append(("box", p.x, p.y, s.x, s.y, yaw))
            for c in e.cylinders:
                ep.obstacles.append(("disc", c.pose.position.x, c.pose.position.y, c.size.x / 2))
        elif e.id.startswith("robot/"):
            prims = list(e.cylinders) + list(e.spheres)
            if prims:
                ep.radius[e.id[len("robot/"):]] = prims[0].size.x / 2


def coverage_series(ep: Episode) -> np.ndarray:
    """Per step: the share of catchers and observers within C2 (``comms.range``) of their
    nearest communication robot (NaN without communication robots), as the simulator's
    ``comm_coverage`` counts it (every one covered → the step counts)."""
    comms = ep.of_kind("comm")
    served = ep.of_kind("catcher") + ep.of_kind("observer")
    if not comms or not served:
        return np.full(len(ep.times), np.nan)
    c2 = float(ep.scenario.get("comms", {}).get("range", 0.0))
    w = np.stack([ep.positions[a] for a in comms], 1)  # (T, k, 2)
    s = np.stack([ep.positions[a] for a in served], 1)  # (T, m, 2)
    d = np.linalg.norm(s[:, :, None, :] - w[:, None, :, :], axis=-1).min(-1)  # (T, m)
    return (d <= c2).mean(1)


def _arena(ax: Any, ep: Episode) -> None:
    from matplotlib.patches import Circle, Rectangle
    from matplotlib.transforms import Affine2D

    width, height = ep.scenario["arena"]["width"], ep.scenario["arena"]["height"]
    ax.add_patch(Rectangle((0, 0), width, height, fill=False, lw=1.5, ec="0.3"))
    for o in ep.obstacles:
        if o[0] == "box":
            _, cx, cy, w, h, yaw = o
            r = Rectangle((cx - w / 2, cy - h / 2), w, h, fc="#8c6d4f", ec="none", alpha=0.8)
            r.set_transform(Affine2D().rotate_around(cx, cy, yaw) + ax.transData)
            ax.add_patch(r)
        else:
            _, cx, cy, rad = o
            ax.add_patch(Circle((cx, cy), rad, fc="#8c6d4f", ec="none", alpha=0.8))
    ax.set_xlim(-1, width + 1)
    ax.set_ylim(-1, height + 1)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _legend(ax: Any, ep: Episode) -> None:
    from matplotlib.lines import Line2D

    kinds = [k for k in KIND_COLORS if ep.of_kind(k)]
    ax.legend([Line2D([], [], color=KIND_COLORS[k], lw=2) for k in kinds], [KIND_LABELS[k] for k in kinds],
              loc="upper right", fontsize=7, framealpha=0.8)


def _title(ep: Episode, what: str) -> str:
    extra = ""
    if ep.metrics and "catch_steps" in ep.metrics:
        extra = f", catch steps {ep.metrics['catch_steps']:.0f}"
    return f"{ep.scenario.get('id', '?')} episode {ep.index}: {what} ({len(ep.times)} steps{extra})"


def plot_trajectories(ep: Episode, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    _arena(ax, ep)
    for a, p in ep.positions.items():
        c = KIND_COLORS.get(kind_of(a), "k")
        ax.plot(p[:, 0], p[:, 1], color=c, lw=1.2, alpha=0.85)
        ax.plot(*p[0], "o", color=c, ms=5, mfc="white")
        ax.plot(*p[-1], "s", color=c, ms=5)
    _legend(ax, ep)
    ax.set_title(_title(ep, "trajectories"), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_end_scene(ep: Episode, path: Path) -> None:
    import matplotlib.pyplot as plt
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(6.4, 6.4))
    _arena(ax, ep)
    catch_r = float(ep.scenario.get("episode", {}).get("catch_radius", 0.0))
    c2 = float(ep.scenario.get("comms", {}).get("range", 0.0))
    comms = ep.of_kind("comm")
    for a in ep.of_kind("catcher") + ep.of_kind("observer"):
        if comms:
            p = ep.positions[a][-1]
            d = [np.linalg.norm(ep.positions[w][-1] - p) for w in comms]
            w = comms[int(np.argmin(d))]
            q = ep.positions[w][-1]
            ax.plot([p[0], q[0]], [p[1], q[1]], "-", lw=0.8, color="#2ca02c" if min(d) <= c2 else "#d62728", alpha=0.7)
    for a, p in ep.positions.items():
        k = kind_of(a)
        c = KIND_COLORS.get(k, "k")
        alive = ep.alive.get(a, [True])[-1]
        ax.add_patch(Circle(tuple(p[-1]), max(ep.radius.get(a, 0.3), 0.3), fc=c, ec="k", lw=0.5, alpha=1.0 if alive else 0.3))
        if k == "catcher" and catch_r > 0:
            ax.add_patch(Circle(tuple(p[-1]), catch_r, fill=False, ec=c, ls="--", lw=0.8))
        ax.annotate(a, tuple(p[-1]), xytext=(4, 4), textcoords="offset points", fontsize=6)
    _legend(ax, ep)
    ax.set_title(_title(ep, f"end scene at t = {ep.times[-1] - ep.times[0]:.1f} s"), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_coverage(ep: Episode, path: Path) -> dict[str, Any]:
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(11, 5))
    grid = fig.add_gridspec(2, 2, width_ratios=[1, 1.3])
    ax = fig.add_subplot(grid[:, 0])
    cx, dx = fig.add_subplot(grid[0, 1]), fig.add_subplot(grid[1, 1])
    _arena(ax, ep)
    for a in ep.of_kind("runner"):
        ax.plot(*ep.positions[a].T, color=KIND_COLORS["runner"], lw=0.8, alpha=0.35)
    for a in ep.of_kind("observer") + ep.of_kind("comm"):
        p = ep.positions[a]
        ax.plot(p[:, 0], p[:, 1], color=KIND_COLORS[kind_of(a)], lw=1.3)
        ax.plot(*p[0], "o", color=KIND_COLORS[kind_of(a)], ms=5, mfc="white")
    _legend(ax, ep)
    ax.set_title("observer and communication-robot paths (runners faint)", fontsize=9)
    t = np.asarray(ep.times) - ep.times[0]
    cov = coverage_series(ep)
    out: dict[str, Any] = {"coverage_mean": None, "all_covered_share": None}
    if not np.all(np.isnan(cov)):
        cx.plot(t, cov, color=KIND_COLORS["comm"], lw=1.2)
        out = {"coverage_mean": float(np.nanmean(cov)), "all_covered_share": float(np.mean(cov >= 1.0))}
        cx.set_title(f"catchers and observers within C2 of a comm robot: all of them {out['all_covered_share']:.0%} "
                     "of steps", fontsize=9)
    else:
        cx.set_title("no communication robots", fontsize=9)
    cx.set_ylim(-0.05, 1.05)
    cx.set_ylabel("share covered")
    runners = ep.of_kind("runner")
    for a in ep.of_kind("observer"):
        if runners:
            d = np.min([np.linalg.norm(ep.positions[a] - ep.positions[r], axis=1) for r in runners], axis=0)
            dx.plot(t, d, lw=1.0, color=KIND_COLORS["observer"], alpha=0.5 + 0.5 * (a.endswith("_0")), label=a)
    follow = ep.scenario.get("metrics", {}).get("follow_radius")
    if follow is not None and ep.of_kind("observer"):
        dx.axhline(float(follow), color="0.4", ls="--", lw=0.8, label=f"follow radius {float(follow):g} m")
    dx.set_xlabel("t (s)")
    dx.set_ylabel("observer to nearest\nrunner (m)")
    if ep.of_kind("observer"):
        dx.legend(fontsize=7, loc="upper right")
    fig.suptitle(_title(ep, "coverage"), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return out


def write_gif(ep: Episode, path: Path, stride: int = 5, fps: int = 10, trail: int = 30) -> int:
    """The episode animated, every ``stride``-th step, each robot with a ``trail``-step tail."""
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    fig, ax = plt.subplots(figsize=(4.8, 4.8))
    _arena(ax, ep)
    _legend(ax, ep)
    agents = ep.agents
    dots = {a: ax.plot([], [], "o", color=KIND_COLORS.get(kind_of(a), "k"), ms=6, mec="k", mew=0.4)[0] for a in agents}
    tails = {a: ax.plot([], [], "-", color=KIND_COLORS.get(kind_of(a), "k"), lw=1.0, alpha=0.6)[0] for a in agents}
    title = ax.set_title(f"{ep.scenario.get('id', '?')}  t = {0.0:5.1f} s", fontsize=8)
    frames = list(range(0, len(ep.times), max(1, stride)))
    if frames[-1] != len(ep.times) - 1:
        frames.append(len(ep.times) - 1)

    def draw(i: int) -> list[Any]:
        for a in agents:
            p = ep.positions[a]
            dots[a].set_data([p[i, 0]], [p[i, 1]])
            lo = max(0, i - trail * max(1, stride))
            tails[a].set_data(p[lo:i + 1, 0], p[lo:i + 1, 1])
            dots[a].set_alpha(1.0 if ep.alive.get(a, [True] * (i + 1))[i] else 0.3)
        title.set_text(f"{ep.scenario.get('id', '?')}  t = {ep.times[i] - ep.times[0]:5.1f} s")
        return [*dots.values(), *tails.values(), title]

    fig.tight_layout()
    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    anim.save(path, writer=PillowWriter(fps=fps), dpi=80)
    plt.close(fig)
    return len(frames)


def replay(path: Path, out: Path, episode: int = 0, stride: int = 5, gif: bool = True) -> dict[str, Any]:
    """Draws episode ``episode`` of ``path`` into ``out`` (see the module docs); returns the summary."""
    import matplotlib

    matplotlib.use("Agg")
    ep = read_episode(Path(path), episode)
    out.mkdir(parents=True, exist_ok=True)
    plot_trajectories(ep, out / "trajectories.png")
    plot_end_scene(ep, out / "end_scene.png")
    cov = plot_coverage(ep, out / "coverage.png")
    gif_frames = write_gif(ep, out / "episode.gif", stride=stride) if gif else 0
    written = ["trajectories.png", "end_scene.png", "coverage.png"] + (["episode.gif"] if gif else [])
    summary = {
        "recording": str(path),
        "scenario": ep.scenario.get("id"),
        "episode": episode,
        "steps": len(ep.times),
        "robots": ep.agents,
        "obstacles": len(ep.obstacles),
        "metrics": ep.metrics,
        **cov,
        "gif_frames": gif_frames,
        "files": written,
    }
    (out / "replay.json").write_text(json.dumps(_finite(summary), indent=2, allow_nan=False) + "\n")
    return summary


def _finite(obj: Any) -> Any:
    """``obj`` with NaN/inf floats as None (strict JSON)."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="corral replay", description=__doc__.split("\n\n")[0].split(": ", 1)[-1],
                                epilog="Files: trajectories.png (Fig. 11), end_scene.png (Fig. 17), coverage.png "
                                       "(Figs. 19, 20), episode.gif, replay.json.")
    p.add_argument("recording", help="MCAP file written by corral eval --record, VecEnv.record or corral-server record")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--episode", type=int, default=0, help="episode of the recording, 0-based (default: %(default)s)")
    p.add_argument("--stride", type=int, default=5, help="GIF: one frame every N steps (default: %(default)s)")
    p.add_argument("--no-gif", action="store_true", help="skip the animation")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    path = Path(args.recording)
    if not path.is_file():
        raise OSError(f"{path}: no such recording")
    if args.episode < 0 or args.stride < 1:
        raise ValueError("--episode must be >= 0 and --stride >= 1")
    s = replay(path, Path(args.out), args.episode, args.stride, gif=not args.no_gif)
    m = s["metrics"] or {}
    print(f"{args.out}: {', '.join(s['files'])} — episode {s['episode']} of {s['scenario']}, {s['steps']} steps, "
          f"{len(s['robots'])} robots" + (f", catch steps {m['catch_steps']:.0f}" if "catch_steps" in m else ""))
    return 0
