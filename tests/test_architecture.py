"""The package's layering: no import cycles between modules, the runtime path free of the simulator, and
no module over MAX_MODULE_LINES lines without a stated reason.

The import graph is read from the source (``ast``), counting imports inside functions too: an
import hidden in a function still ties the two modules together.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "handfusion"

#: Cycles known and being removed; each entry is the set of modules of one strongly connected
#: component.  A new cycle, or one of these growing, fails the test.
ALLOWED_CYCLES: set[frozenset[str]] = set()  # none: a cycle needs a stated reason here

#: The modules a live tracking session imports (sources, estimators, fusion, sinks).
RUNTIME_MODULES = (
    "handfusion.camera",
    "handfusion.wearable",
    "handfusion.sensors.depth.estimator",
    "handfusion.sensors.depth.crop",
    "handfusion.sensors.depth.files",
    "handfusion.sensors.glove",
    "handfusion.sensors.imu",
    "handfusion.fusion.tracker",
    "handfusion.devices.serial",
    "handfusion.devices.emulators",
    "handfusion.devices.specs",
    "handfusion.devices.realsense",
    "handfusion.devices.osc",
    "handfusion.devices.reader",
    "handfusion.sinks",
    "handfusion.sinks.files",
    "handfusion.sinks.osc",
    "handfusion.sinks.websocket",
    "handfusion.live.pipeline",
    "handfusion.live.replay",
)
#: Runtime modules that still need the simulator, with the reason (none today).
RUNTIME_NEEDS_SIM: dict[str, str] = {}

#: Rooms downstream of the estimators (``sensors/``): fusion, its sinks, the viewer, evaluation,
#: the live loop and scale-out.  An estimator importing one of them imports upward.
DOWNSTREAM_OF_SENSORS = ("fusion", "sinks", "viz", "eval", "live", "scale")
#: Estimator modules that still import a downstream room, with the reason.
SENSORS_IMPORT_DOWNSTREAM: dict[str, str] = {}

#: A module longer than this (lines of text) is split by concern, or listed in LONG_MODULES.
MAX_MODULE_LINES = 600
#: Modules left over MAX_MODULE_LINES, each with what makes it one piece.  A new long module fails
#: the test, and so does an entry here whose module is no longer long.
LONG_MODULES: dict[str, str] = {
    "handfusion.sensors.glove.calibrator": (
        "GloveCalibrator is one stateful object (its label buffers, held-out gate, refits and predicted "
        "error share its state) and is most of the module"
    ),
    "handfusion.sensors.glove.model": (
        "the GloveModel base class holds the pipeline both models share (sensor checks, standardisation, "
        "linear and variance heads, the Jacobian the calibrator refits through)"
    ),
}


def module_names(root: Path) -> dict[str, Path]:
    """``{dotted name: path}`` of every module under the package directory ``root``."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = path.relative_to(root.parent).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def import_graph(root: Path) -> dict[str, dict[str, int]]:
    """``{module: {imported module: first line}}`` over the package at ``root``, every ``import``
    statement (top level, in functions, in classes); ``from a import b`` counts as ``a.b`` where that
    is a module, else ``a``.  Only edges between the package's own modules."""
    mods = module_names(root)
    top = root.name
    graph: dict[str, dict[str, int]] = {m: {} for m in mods}
    for mod, path in mods.items():
        package = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = ".".join(package[: len(package) - node.level + 1] + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            for t in targets:
                if (t == top or t.startswith(top + ".")) and t in mods and t != mod:
                    graph[mod].setdefault(t, node.lineno)
    return graph


def strongly_connected(graph: dict[str, dict[str, int]]) -> list[frozenset[str]]:
    """The components of more than one module (Tarjan, iterative)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []
    counter = 0
    for start in graph:
        if start in index:
            continue
        work = [(start, iter(graph[start]))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(graph[w])))
                    break
                if w in on_stack:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    comp = set()
                    while True:
                        w = stack.pop()
                        on_stack.discard(w)
                        comp.add(w)
                        if w == v:
                            break
                    if len(comp) > 1:
                        out.append(frozenset(comp))
    return out


def a_cycle(graph: dict[str, dict[str, int]], component: frozenset[str]) -> str:
    """One cycle through ``component``, as ``a -> b (line n) -> ... -> a``."""
    start = min(component)
    paths = {start: [start]}
    frontier = [start]
    while frontier:  # breadth first: the shortest way back to start
        nxt = []
        for v in frontier:
            for w in sorted(graph[v]):
                if w == start:
                    path = paths[v] + [start]
                    return " -> ".join(
                        f"{b} (line {graph[a][b]} of {a})" if i else b for i, (a, b) in enumerate(zip([None] + path[:-1], path))
                    )
                if w in component and w not in paths:
                    paths[w] = paths[v] + [w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError(f"no cycle through {sorted(component)}")


def module_lengths(root: Path) -> dict[str, int]:
    """``{dotted name: lines}`` of every module under the package directory ``root``."""
    return {m: len(path.read_text().splitlines()) for m, path in module_names(root).items()}


def test_module_lengths_count_the_lines_of_each_module(tmp_path):
    pkg = tmp_path / "toy"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text('"""doc"""\n')
    (pkg / "sub" / "long.py").write_text("x = 1\n" * 601)
    (pkg / "edge.py").write_text("x = 1\n" * 599 + "y = 2")  # no newline at the end: still 600 lines
    assert module_lengths(pkg) == {"toy": 0, "toy.sub": 1, "toy.sub.long": 601, "toy.edge": 600}


def test_no_module_is_over_the_limit_without_a_stated_reason():
    lengths = module_lengths(PACKAGE)
    assert lengths["handfusion.sensors.depth.estimator"] > 100  # it read the package
    long = {m: n for m, n in lengths.items() if n > MAX_MODULE_LINES}
    unlisted = {m: n for m, n in sorted(long.items()) if m not in LONG_MODULES}
    assert not unlisted, (
        f"modules over {MAX_MODULE_LINES} lines (split them by concern, or list them in LONG_MODULES with "
        f"what makes each one piece): {unlisted}"
    )
    gone = sorted(set(LONG_MODULES) - set(long))
    assert not gone, f"these modules are no longer over {MAX_MODULE_LINES} lines, remove them from LONG_MODULES: {gone}"
    assert all(reason.strip() for reason in LONG_MODULES.values())


def test_the_scanner_finds_a_cycle_hidden_in_a_function(tmp_path):
    pkg = tmp_path / "toy"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "sub" / "a.py").write_text("from . import b\n")
    (pkg / "sub" / "b.py").write_text("import os\n\n\ndef f():\n    from ..c import g\n    return g\n")
    (pkg / "c.py").write_text("class K:\n    def m(self):\n        import toy.sub.a\n\n\ng = 1\n")
    (pkg / "d.py").write_text("from .sub import a\nfrom toy import c\n")  # imports into the cycle, not part of it
    graph = import_graph(pkg)
    assert graph["toy.sub.b"] == {"toy.c": 5} and graph["toy.d"] == {"toy.sub.a": 1, "toy.c": 2}
    assert strongly_connected(graph) == [frozenset({"toy.sub.a", "toy.sub.b", "toy.c"})]
    assert a_cycle(graph, strongly_connected(graph)[0]) == (
        "toy.c -> toy.sub.a (line 3 of toy.c) -> toy.sub.b (line 1 of toy.sub.a) -> toy.c (line 5 of toy.sub.b)"
    )


def test_no_import_cycles_between_modules():
    graph = import_graph(PACKAGE)
    assert len(graph) > 100 and graph["handfusion.sensors.depth.estimator"]  # it read the package
    components = strongly_connected(graph)
    new = [a_cycle(graph, c) for c in components if c not in ALLOWED_CYCLES]
    assert not new, "import cycles (imports inside functions count):\n" + "\n".join(new)
    gone = [sorted(c) for c in ALLOWED_CYCLES if c not in components]
    assert not gone, f"these allowed cycles are gone, remove them from ALLOWED_CYCLES: {gone}"


def test_the_bottom_modules_import_no_other_part_of_the_package():
    graph = import_graph(PACKAGE)
    assert set(graph["handfusion.camera"]) == set()
    assert set(graph["handfusion.conventions"]) == set()
    assert set(graph["handfusion.wearable"]) <= {"handfusion.hand.rotations"}


def test_the_estimators_import_no_room_downstream_of_them():
    graph = import_graph(PACKAGE)
    rooms = tuple(f"handfusion.{room}" for room in DOWNSTREAM_OF_SENSORS)
    upward = {}
    for m, targets in graph.items():
        hits = sorted(t for t in targets if ".".join(t.split(".")[:2]) in rooms)
        if m.startswith("handfusion.sensors.") and hits:
            upward[m] = hits
    unlisted = {m: t for m, t in upward.items() if m not in SENSORS_IMPORT_DOWNSTREAM}
    assert not unlisted, f"estimator modules importing rooms downstream of them: {unlisted}"
    gone = sorted(set(SENSORS_IMPORT_DOWNSTREAM) - set(upward))
    assert not gone, f"these modules no longer import downstream, remove them from SENSORS_IMPORT_DOWNSTREAM: {gone}"


@pytest.mark.parametrize("modules", [RUNTIME_MODULES], ids=["runtime"])
def test_the_runtime_path_does_not_load_the_simulator(modules):
    code = textwrap.dedent(
        f"""
        import importlib, sys
        for name in {list(modules)!r}:
            before = set(sys.modules)
            importlib.import_module(name)
            for loaded in sorted(set(sys.modules) - before):
                if loaded == "handfusion.sim" or loaded.startswith("handfusion.sim."):
                    print(name, loaded)
        """
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    pulled = {}
    for line in run.stdout.split("\n"):
        if line.strip():
            importer, sim_module = line.split()
            pulled.setdefault(importer, []).append(sim_module)
    unexpected = {m: s for m, s in pulled.items() if m not in RUNTIME_NEEDS_SIM}
    assert not unexpected, f"runtime modules that load the simulator (the first importer of each): {unexpected}"
