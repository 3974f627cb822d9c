"""Where a result came from: the commit (and whether the tree was dirty), the command line,
the package versions that change numbers, and the machine. `corral train` writes it into
`summary.json` and every checkpoint, `corral eval --team …` into `eval.json`, so a table can
be traced to the code and machine that made it and re-run.

Nothing here reads a clock: two runs of one command on one machine record the same
provenance (`tests/python/test_reproducible.py`).
"""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from functools import lru_cache
from pathlib import Path
from typing import Any


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


def source(cwd: str | os.PathLike[str] | None = None) -> dict[str, Any]:
    """The git commit of the working directory's checkout (`None` outside one) and whether
    tracked files differ from it (`dirty`; untracked files do not count)."""
    where = Path(cwd or os.getcwd())
    commit = _git(["rev-parse", "HEAD"], where)
    if not commit:
        return {"commit": None, "dirty": None}
    status = _git(["status", "--porcelain", "--untracked-files=no"], where)
    return {"commit": commit, "dirty": None if status is None else bool(status)}


#: The instruction-set flags of `/proc/cpuinfo` that select different CPU kernels (and so
#: can change a float's last bits between machines); `machine()["isa"]` lists those present.
KERNEL_FLAGS = ("avx", "avx2", "fma", "avx512f", "avx512_bf16", "avx512_vnni", "amx_tile")


@lru_cache(maxsize=1)
def _cpu() -> dict[str, Any]:
    """`/proc/cpuinfo`'s CPU name, family/model ids and `KERNEL_FLAGS` present (of its first
    processor; all are alike)."""
    try:
        first = Path("/proc/cpuinfo").read_text().split("\n\n", 1)[0]
    except OSError:
        first = ""
    info = {k.strip().lower(): v.strip() for k, _, v in (line.partition(":") for line in first.splitlines())}
    have = set(info["flags"].split()) if "flags" in info else None
    return {"cpu": info.get("model name") or platform.processor() or None,
            "cpu_id": f"family {info['cpu family']} model {info['model']}" if {"cpu family", "model"} <= set(info)
            else None,
            "isa": None if have is None else [f for f in KERNEL_FLAGS if f in have]}


def machine() -> dict[str, Any]:
    """CPU model (with its family/model ids, for a generic name such as a VM's "AMD EPYC"), the
    kernel-relevant ISA flags, torch's CPU kernel level (`torch_cpu`, e.g. AVX512; None while
    torch is not imported), logical cores, OS and the CUDA device (when torch sees one)."""
    gpu, torch_cpu = None, None
    torch = sys.modules.get("torch")
    if torch is not None:
        torch_cpu = torch.backends.cpu.get_cpu_capability()
        if torch.cuda.is_available():
            gpu = torch.cuda.get_device_name(0)
    return {**_cpu(), "torch_cpu": torch_cpu, "cores": os.cpu_count(), "os": platform.platform(), "gpu": gpu}


def packages() -> dict[str, str | None]:
    """Versions of what changes the numbers: corral, Python, numpy, torch (None when absent)."""
    from importlib import metadata

    out: dict[str, str | None] = {"python": platform.python_version()}
    for name in ("corral", "numpy", "torch", "highspy"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def provenance(argv: list[str] | None = None) -> dict[str, Any]:
    """The provenance block: `source`, `command` (the program's argv), `packages`, `machine`."""
    args = sys.argv if argv is None else argv
    return {**source(), "command": [Path(args[0]).name, *args[1:]] if args else [],
            "packages": packages(), "machine": machine()}
