"""The package's imports flow one way (docs/ARCHITECTURE.md): no cycles, no `_private` names taken
from another module, and every import inside a layer that the layer may use.

Every import counts, also those inside functions (lazy imports are still dependencies). The graph is
read with ``ast`` from the source files, so nothing is imported to check it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TOP = ("robot", "kernels", "learn", "render")

# Layers, lowest first. A module may import its own layer and the layers listed for it.
LAYERS = {
    "robot": set(),
    "kernels": {"robot"},
    "learn": {"robot", "kernels"},  # learn/*.py: shared helpers (checkpoint, distributed, training)
    "learn.rl": {"robot", "kernels", "learn"},
    "learn.diffusion": {"robot", "kernels", "learn", "learn.rl"},
    "learn.evaluation": {"robot", "kernels", "learn", "learn.rl", "learn.diffusion"},
    "render": {"robot", "kernels"},
    "learn.app": {"robot", "kernels", "learn", "learn.rl", "learn.diffusion", "learn.evaluation", "render"},
    "cli": {"robot", "kernels", "learn", "learn.rl", "learn.diffusion", "learn.evaluation", "render", "learn.app"},
}


def module_files() -> dict[str, Path]:
    """Dotted module name (``robotmdm.learn.rl.critic``, ``cli``) -> source file."""
    mods = {"cli": REPO / "cli.py"}
    for top in TOP:
        for p in sorted((REPO / top).rglob("*.py")):
            rel = p.relative_to(REPO).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods["robotmdm." + ".".join(parts)] = p
    return mods


def layer_of(module: str) -> str:
    if module == "cli":
        return "cli"
    parts = module.removeprefix("robotmdm.").split(".")
    if parts[0] == "learn" and len(parts) > 1 and parts[1] in ("rl", "diffusion", "evaluation", "app"):
        return f"learn.{parts[1]}"
    return parts[0]


def imports_of(path: Path, mods: dict[str, Path]) -> list[tuple[str, str, int]]:
    """(imported module, imported name or '', line) for every robotmdm import in the file."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("robotmdm"):
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                out.append((sub, "", node.lineno) if sub in mods else (node.module, a.name, node.lineno))
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("robotmdm"):
                    out.append((a.name, "", node.lineno))
    return out


def import_graph():
    mods = module_files()
    edges = {m: {} for m in mods}
    for m, p in mods.items():
        for target, name, line in imports_of(p, mods):
            edges[m].setdefault(target, []).append((name, line))
    return mods, edges


def find_cycles(edges: dict[str, dict]) -> list[list[str]]:
    """Every elementary cycle's members, found by Tarjan's strongly connected components."""
    index, low, stack, on, comps, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in edges.get(v, {}):
            if w not in edges:
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in edges.get(v, {}):
                comps.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    return comps


def test_every_robotmdm_import_names_a_module_of_the_package():
    mods, edges = import_graph()
    missing = [f"{m} imports {t}" for m, out in edges.items() for t in out if t not in mods]
    assert not missing, missing


def test_no_import_cycles():
    _, edges = import_graph()
    assert find_cycles(edges) == []


def test_no_private_names_from_other_modules():
    mods, edges = import_graph()
    bad = [
        f"{m}:{line} takes {t}.{name}"
        for m, out in edges.items()
        for t, uses in out.items()
        for name, line in uses
        if name.startswith("_") and not name.startswith("__") and t != m
    ]
    bad += [f"{m} imports private module {t}" for m, out in edges.items() for t in out if t.split(".")[-1][:1] == "_"]
    assert not bad, bad


def test_imports_respect_the_layers():
    mods, edges = import_graph()
    bad = []
    for m, out in edges.items():
        mine = layer_of(m)
        for t, uses in out.items():
            theirs = layer_of(t)
            if theirs != mine and theirs not in LAYERS[mine]:
                bad.append(f"{m}:{uses[0][1]} ({mine}) imports {t} ({theirs})")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize(
    "edges, cycles",
    [
        ({"a": {"b": []}, "b": {"a": []}}, [["a", "b"]]),
        ({"a": {"b": []}, "b": {"c": []}, "c": {}}, []),
        ({"a": {"b": []}, "b": {"c": []}, "c": {"a": []}, "d": {"a": []}}, [["a", "b", "c"]]),
        ({"a": {"a": []}}, [["a"]]),
    ],
)
def test_cycle_finder_on_hand_made_graphs(edges, cycles):
    assert find_cycles(edges) == cycles


def test_layer_check_catches_an_upward_import(tmp_path):
    """The checks would fail on a module that imports upward or takes a private name."""
    src = tmp_path / "m.py"
    src.write_text("from robotmdm.learn.app.pipeline import _stage\nimport robotmdm.render.video\n")
    mods = module_files()
    got = imports_of(src, mods)
    assert ("robotmdm.learn.app.pipeline", "_stage", 1) in got or ("robotmdm.learn.app.pipeline._stage", "", 1) in got
    assert layer_of("robotmdm.learn.app.pipeline") not in LAYERS["render"]
    assert layer_of("robotmdm.render.video") == "render" and "render" not in LAYERS["learn.rl"]


def test_tests_import_their_helpers_as_top_level_modules():
    """tests/ is not a package: pytest puts the folder itself on sys.path, so a shared helper is
    ``from test_finetune import ...``. ``from tests.test_finetune import ...`` resolves only when the
    repository root happens to be on sys.path too (``python -m pytest``, a PYTHONPATH), and CI has
    neither: session 18's submission failed collection that way."""
    bad = []
    for path in sorted((REPO / "tests").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            bad += [f"{path.name}:{node.lineno} {n}" for n in names if n == "tests" or n.startswith("tests.")]
    assert not bad, f"imports through a `tests` package: {bad}"
