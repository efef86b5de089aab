"""The package's layout (issue 13): the import graph, built from the source with ``ast``, has no
cycles, its layers point one way, and no module is over ~500 lines unless it holds one idea.

Every import counts, at module level or inside a function (a lazy import hides a cycle from
Python but not from a reader), except those under ``if TYPE_CHECKING:`` (annotations only)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parent.parent / "src"
PKG = SRC / "tiltfusion"

#: layer of each top-level room (subpackage or module); an import may only point to the same
#: layer or a lower one, and within a layer only between the rooms listed in SAME_LAYER
LAYERS = {
    "errors": 0, "files": 0, "geometry": 0, "registry": 0, "lazy": 0,
    "sensors": 1,
    "estimators": 2,
    "io": 3, "kernel_cache": 3, "tuning": 3, "sim": 3, "reference": 3, "filtering": 3,
    "export": 4, "batch": 4, "tune_log": 4, "live": 4, "experiments": 4, "plots": 4,
    "cli": 5, "__main__": 6, "__init__": 6,
}
#: imports between rooms of one layer (importer, imported): the simulations write logs and wire
#: frames (io) and score the self-tuning on held-out logs (tuning); calibration and the 3-D tuning
#: read 6-axis logs and profiles (io); the log filters read and write logs (io) and take the
#: tuning policy's filter choice (tuning), the live stream runs their columns and premise check
#: (filtering); the experiments and the per-file filter job draw (plots)
SAME_LAYER = {("sim", "io"), ("sim", "tuning"), ("tuning", "io"), ("filtering", "io"), ("io", "filtering"),
              ("filtering", "tuning"), ("experiments", "plots"), ("batch", "plots"), ("batch", "filtering"),
              ("tune_log", "plots")}
#: the imports against the layers still there, each with why (lazy, inside one function)
UPWARD = {
    ("sensors.models", "sensors.presets"): "get_profile falls back to the datasheet presets, which build "
                                           "SensorProfiles: a lazy cycle inside sensors/ (presets should own get_profile)",
    ("filtering", "plots.figures"): "filter --plot on a 6-axis log: the figure is drawn from the chunked "
                                    "loop's estimates inside filter_imu_log",
}
#: modules over MAX_LINES that hold one idea each (and why they stay whole)
MAX_LINES = 520
LONG_MODULES = {
    "cli": "the command-line layer: one click command per CLI verb, each a thin call into the library",
    "estimators.tilt3d_step": "the 3-D tilt filter's step, as plain functions, and its two compiled entry points",
    "tuning.selftune": "the self-tuning: the innovation likelihood, its optimiser and the confidence intervals",
    "sim.robot.closedloop": "the closed-loop balance simulation: scenarios, the loop and its metrics",
    "tuning.calibrate": "calibration from a still log: offsets, noise, drift model, Allan fits (1- and 6-axis)",
    "estimators.rewrite": "the one step rewriter: its rules (fold, inline with Python's or C's locals) and what "
                          "they make (the streaming closures, numba's cacheable copies, the C translator's text)",
}


def _modules() -> dict[str, Path]:
    out = {}
    for f in PKG.rglob("*.py"):
        rel = f.relative_to(PKG).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        out[".".join(parts) if parts else "__init__"] = f
    for f in PKG.rglob("_*.c"):  # a C extension module (setup.py): imports nothing of the package
        out[".".join(f.relative_to(PKG).with_suffix("").parts)] = f
    return out


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, f in mods.items():
        is_pkg = f.name == "__init__.py"
        here = [] if mod == "__init__" else mod.split(".")
        base = here if is_pkg else here[:-1]
        if f.suffix != ".py":
            continue
        tree = ast.parse(f.read_text(encoding="utf-8"))
        typing_only = {id(n) for node in ast.walk(tree) if isinstance(node, ast.If)
                       and ast.unparse(node.test).endswith("TYPE_CHECKING") for n in ast.walk(node)}
        for node in ast.walk(tree):
            if id(node) in typing_only:
                continue
            targets = []
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    up = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                    parent = up + (node.module.split(".") if node.module else [])
                elif node.module and (node.module == "tiltfusion" or node.module.startswith("tiltfusion.")):
                    parent = node.module.split(".")[1:]
                else:
                    continue
                for a in node.names:  # `from . import stream` names a module
                    sub = ".".join(parent + [a.name])
                    targets.append(sub if sub in mods else ".".join(parent))
            elif isinstance(node, ast.Import):
                targets = [".".join(a.name.split(".")[1:]) for a in node.names if a.name.startswith("tiltfusion.")]
            for t in targets:
                t = t or "__init__"
                while t not in mods and "." in t:
                    t = t.rsplit(".", 1)[0]
                if t in mods and t != mod:
                    graph[mod].add(t)
    return graph


def _room(mod: str) -> str:
    return mod.split(".")[0]


def test_graph_sees_the_package():
    g = _graph()
    assert len(g) > 40 and "io.logs" in g and "sensors.models" in g["io.logs"]


def test_no_import_cycles():
    g = _graph()
    cycles, state = [], {}

    def visit(m, stack):
        state[m] = 1
        stack.append(m)
        for n in sorted(g[m]):
            if (m, n) in UPWARD:
                continue
            if state.get(n) == 1:
                cycles.append(stack[stack.index(n):] + [n])
            elif n not in state:
                visit(n, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(g):
        if m not in state:
            visit(m, [])
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)


def test_layers_point_one_way():
    g = _graph()
    bad = []
    for m, deps in g.items():
        a = _room(m)
        for n in deps:
            b = _room(n)
            if a == b or b == "errors" or n == "__init__" or (m, n) in UPWARD:  # __init__: the package's __version__
                continue
            assert a in LAYERS and b in LAYERS, f"{m} or {n}: a room missing from LAYERS"
            if LAYERS[b] > LAYERS[a] or (LAYERS[b] == LAYERS[a] and (a, b) not in SAME_LAYER):
                bad.append(f"{m} -> {n}")
    assert not bad, "imports against the layers: " + ", ".join(sorted(bad))
    stale = [k for k in UPWARD if k[1] not in g.get(k[0], ())]
    assert not stale, f"UPWARD lists imports that are gone: {stale}"


def test_no_module_over_500_lines_unless_one_idea():
    long = {m: len(f.read_text(encoding="utf-8").splitlines()) for m, f in _modules().items()}
    over = {m: n for m, n in long.items() if n > MAX_LINES and m not in LONG_MODULES}
    assert not over, f"modules over {MAX_LINES} lines (split them, or list them with a reason): {over}"
    stale = [m for m in LONG_MODULES if m not in long]
    assert not stale, f"LONG_MODULES lists modules that no longer exist: {stale}"


@pytest.mark.parametrize("room", sorted(r for r in LAYERS if (PKG / r).is_dir()))
def test_each_room_says_what_it_holds(room):
    doc = ast.get_docstring(ast.parse((PKG / room / "__init__.py").read_text(encoding="utf-8")))
    assert doc and "may import" in doc.lower(), f"tiltfusion/{room}/__init__.py: a docstring saying what lives there and what it may import"
