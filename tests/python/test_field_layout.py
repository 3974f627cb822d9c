"""The output fields' dtypes and shapes come from the spec only (`corral_sim::fields`' one
table): no statement in `python/corral` reads an output field by its literal name and also
names a dtype or a size past 2 (a field width such as the runner entries' 7 or `vec`'s 9).
Reads the source only; the field names are those of every shipped scenario's spec."""

from __future__ import annotations

import ast
from pathlib import Path

import corral
import pytest

from conftest import ROOT, SCENARIOS

PACKAGE = ROOT / "python" / "corral"
DTYPE_NAMES = {"bool", "bool_", "uint8", "int8", "int16", "int32", "int64", "uint32", "float16", "bfloat16", "float32",
               "float64"}


def output_field_names() -> set[str]:
    """Every buffer name of every shipped scenario's spec (`grid`, `runners_mask`, ...)."""
    names: set[str] = set()
    for path in sorted(SCENARIOS.glob("*.toml")):
        env = corral.VecEnv(corral.load_scenario(str(path)), num_envs=1)
        names.update(env.spec["buffers"])
        for kind in env.spec["kinds"]:
            names.update(kind["buffers"])
    return names


def statements(tree: ast.AST):
    """Each simple statement, and the condition or iterable of a compound one (docstrings
    and comments are not code)."""
    for node in ast.walk(tree):
        if isinstance(node, (ast.Assign, ast.AugAssign, ast.AnnAssign, ast.Return)):
            yield node
        elif isinstance(node, ast.Expr) and not (isinstance(node.value, ast.Constant)
                                                 and isinstance(node.value.value, str)):
            yield node
        elif isinstance(node, (ast.If, ast.While)):
            yield node.test
        elif isinstance(node, ast.For):
            yield node.iter


def layout_restatements(source: str, fields: set[str]) -> list[tuple[int, str, str]]:
    """`(line, field, what)` for each statement that subscripts an output field by its
    literal name and names a dtype (`np.float32`, `"uint8"`) or an int literal above 2."""
    out = []
    for st in statements(ast.parse(source)):
        keys = sorted({n.slice.value for n in ast.walk(st) if isinstance(n, ast.Subscript)
                       and isinstance(n.slice, ast.Constant) and n.slice.value in fields})
        if not keys:
            continue
        named = sorted({n.attr for n in ast.walk(st) if isinstance(n, ast.Attribute) and n.attr in DTYPE_NAMES}
                       | {n.value for n in ast.walk(st) if isinstance(n, ast.Constant) and n.value in DTYPE_NAMES}
                       | {str(n.value) for n in ast.walk(st) if isinstance(n, ast.Constant) and type(n.value) is int
                          and n.value > 2})
        out.extend((st.lineno, k, w) for k in keys for w in named)
    return out


@pytest.fixture(scope="module")
def fields() -> set[str]:
    return output_field_names()


def test_no_module_restates_an_output_fields_dtype_or_shape(fields):
    assert {"grid", "runners", "runners_mask", "vec", "global_state", "metrics"} <= fields
    found = [f"{p.relative_to(ROOT)}:{line}: {key!r} with {what}" for p in sorted(PACKAGE.rglob("*.py"))
             for line, key, what in layout_restatements(p.read_text(encoding="utf-8"), fields)]
    assert not found, "output layout written outside the spec:\n" + "\n".join(found)


def test_the_scan_sees_a_restated_dtype_and_width_but_not_a_docstring(fields):
    source = '''
def f(obs, state):
    """obs["grid"] is uint8 (E, n, 40, 40)."""
    g = obs["grid"].astype(np.float32)
    r = obs["runners"].reshape(-1, 7)
    if obs["runners_mask"].dtype != "bool":
        pass
    return np.asarray(state["catcher"], np.float64)
'''
    found = layout_restatements(source, fields)
    assert (4, "grid", "float32") in found and (5, "runners", "7") in found and (6, "runners_mask", "bool") in found
    assert all(line != 3 for line, _, _ in found)  # the docstring
    assert all(line != 8 for line, _, _ in found)  # a kind, not a field
