"""What the Python extension links: the simulator and the recorder, never zenoh (the env
server's transport) nor tract (the ONNX runtime of `corral-server policy` / `deploy`), so
`pip install .` stays a short build (issue 33); and that it shares the test build's
dependency tree. Read with `cargo tree` (offline, from Cargo.lock), nothing compiled."""

from __future__ import annotations

import subprocess

from conftest import ROOT


def cargo_tree(*args: str) -> list[tuple[str, str]]:
    """`cargo tree` of one build, one `(package, features)` per node it prints (normal
    dependencies, the target's side: build scripts and proc macros resolve apart). A package
    reads `name vX.Y.Z`, with ` (/path)` after it for a path crate."""
    out = subprocess.run(["cargo", "tree", "--locked", "--offline", "-e", "normal,no-proc-macro", "-f", "{p}|{f}",
                          "--prefix", "none", *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout
    nodes = []
    for line in out.splitlines():
        pkg, _, feats = line.removesuffix(" (*)").partition("|")
        if pkg:
            nodes.append((pkg.strip(), feats.strip()))
    return nodes


def linked(*args: str) -> set[str]:
    """Names of every crate one build links."""
    return {pkg.split(" ")[0] for pkg, _ in cargo_tree(*args)}


def test_the_extension_links_neither_zenoh_nor_tract():
    crates = linked("-p", "corral-pybind")
    assert {"corral-sim", "corral-record", "rapier2d", "pyo3", "foxglove"} <= crates
    heavy = sorted(n for n in crates if n.startswith(("zenoh", "tract", "corral-policy", "corral-server")))
    assert heavy == [], f"the extension would link {heavy}"


def test_the_closure_finds_what_the_server_links():
    """The same reading sees zenoh and tract behind corral-server (so the test above can fail)."""
    crates = linked("-p", "corral-server")
    assert {"zenoh", "tract-onnx", "corral-policy", "foxglove", "rapier2d"} <= crates


def resolved_features(*args: str) -> dict[str, set[str]]:
    """`name version -> feature sets` of every registry crate one build links (path crates,
    `name v0.1.0 (/path)`, left out)."""
    crates: dict[str, set[str]] = {}
    for pkg, feats in cargo_tree(*args):
        if "(" not in pkg:
            crates.setdefault(pkg, set()).add(feats)
    return crates


def test_the_wheel_and_the_tests_share_one_dependency_tree():
    """Every crate the extension shares with the tests' build resolves to the same features in
    both, so `make test` compiles it once (crates/pybind/Cargo.toml, "one dependency tree")."""
    wheel = resolved_features("-p", "corral-pybind")
    tests = resolved_features("--workspace", "--exclude", "corral-pybind", "-e", "dev,no-proc-macro")
    drift = {name: (wheel[name], tests[name]) for name in sorted(set(wheel) & set(tests)) if wheel[name] != tests[name]}
    assert not drift, "features differ between the wheel and the test build (wheel | tests): " + "; ".join(
        f"{n}: {sorted(w)} | {sorted(t)}" for n, (w, t) in drift.items())
