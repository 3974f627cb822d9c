"""What the Python extension links: the simulator and the recorder, never zenoh (the env
server's transport) nor tract (the ONNX runtime of `corral-server policy` / `deploy`), so
`pip install .` stays a short build (issue 33). Read from Cargo.lock and the members'
manifests, no cargo run: the lock's dependency lists cover every feature any workspace member
turns on, so a crate this closure misses is not in the wheel."""

from __future__ import annotations

import subprocess
import tomllib

from conftest import ROOT


def lock_packages() -> dict[str, dict]:
    """Cargo.lock's packages by `name` and by `name version` (how its dependency lists name
    them: the version only where one name has several)."""
    lock = tomllib.loads((ROOT / "Cargo.lock").read_text(encoding="utf-8"))
    out: dict[str, dict] = {}
    for pkg in lock["package"]:
        out[f"{pkg['name']} {pkg['version']}"] = pkg
        out.setdefault(pkg["name"], pkg)
    return out


def member_dependencies(crate_dir: str) -> list[str]:
    """The normal and build dependencies of a workspace member (its dev-dependencies, which
    the lock lists too, are not linked into what it builds)."""
    manifest = tomllib.loads((ROOT / "crates" / crate_dir / "Cargo.toml").read_text(encoding="utf-8"))
    names = [*manifest.get("dependencies", {}), *manifest.get("build-dependencies", {})]
    for target in manifest.get("target", {}).values():
        names += [*target.get("dependencies", {}), *target.get("build-dependencies", {})]
    return names


MEMBERS = {"corral-sim": "sim", "corral-sensors": "sensors", "corral-record": "record",
           "corral-policy": "policy", "corral-server": "server", "corral-pybind": "pybind"}


def closure(root: str) -> set[str]:
    """Names of every crate `root` (a workspace member) can link."""
    packages = lock_packages()
    seen: set[str] = set()
    todo = [root]
    while todo:
        name = todo.pop()
        if name.split(" ")[0] in seen:
            continue
        seen.add(name.split(" ")[0])
        if name in MEMBERS:
            todo += member_dependencies(MEMBERS[name])
        else:
            todo += packages[name].get("dependencies", [])
    return seen


def test_the_extension_links_neither_zenoh_nor_tract():
    linked = closure("corral-pybind")
    assert {"corral-sim", "corral-record", "rapier2d", "pyo3", "foxglove"} <= linked
    heavy = sorted(n for n in linked if n.startswith(("zenoh", "tract", "corral-policy", "corral-server")))
    assert heavy == [], f"the extension would link {heavy}"


def test_the_closure_finds_what_the_server_links():
    """The same reading sees zenoh and tract behind corral-server (so the test above can fail)."""
    linked = closure("corral-server")
    assert {"zenoh", "tract-onnx", "corral-policy", "foxglove", "rapier2d"} <= linked


def resolved_features(*args: str) -> dict[str, set[str]]:
    """`cargo tree` of one build: `name version -> feature sets` of every registry crate it links
    through normal dependencies (the target's side; build scripts and proc macros resolve
    apart)."""
    out = subprocess.run(["cargo", "tree", "--locked", "--offline", "-e", "normal,no-proc-macro", "-f", "{p}|{f}", "--prefix", "none", *args],
                         cwd=ROOT, check=True, capture_output=True, text=True).stdout
    crates: dict[str, set[str]] = {}
    for line in out.splitlines():
        pkg, _, feats = line.removesuffix(" (*)").partition("|")
        if pkg and "(" not in pkg:  # registry crates only: path crates read `name v0.1.0 (/path)`
            crates.setdefault(pkg.strip(), set()).add(feats.strip())
    return crates


def test_the_wheel_and_the_tests_share_one_dependency_tree():
    """Every crate the extension shares with the tests' build resolves to the same features in
    both, so `make test` compiles it once (crates/pybind/Cargo.toml, "one dependency tree")."""
    wheel = resolved_features("-p", "corral-pybind")
    tests = resolved_features("--workspace", "--exclude", "corral-pybind", "-e", "dev,no-proc-macro")
    drift = {name: (wheel[name], tests[name]) for name in sorted(set(wheel) & set(tests)) if wheel[name] != tests[name]}
    assert not drift, "features differ between the wheel and the test build (wheel | tests): " + "; ".join(
        f"{n}: {sorted(w)} | {sorted(t)}" for n, (w, t) in drift.items())
