"""The floors of the house: every import runs down (or along a floor), and no import runs in a circle.

``FLOORS`` is the one list of them (docs/architecture.md, "The dependency rule", explains it). A
module belongs to the entry that names the longest prefix of its dotted name (``daemon.net.config``
is on the config floor, the rest of ``daemon.net`` on the net floor); ``daemon.*.cli`` is every
command-line module under ``daemon/``. Every import counts: at the top of a module, inside a
function, under ``TYPE_CHECKING``: a function-local import is still an arrow, and hiding a circle
in one is what this test is for. Only imports of one's own ancestor packages are left out (Python
imports those first whatever the code says).
"""

from __future__ import annotations

import ast
import fnmatch
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("hal", "plant_emulator", "daemon")

#: Lowest first. A module may import modules on its own floor or below, never above.
FLOORS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("hal", ("hal",)),                        # the contract and the backends that need nothing else
    ("plant_emulator", ("plant_emulator",)),  # the physics: reached by the daemon only through hal
    ("base", ("daemon", "daemon.exit_codes", "daemon.extras", "daemon.progress", "daemon.config_locate",
              "daemon.timing", "daemon.systemd")),
    ("config", ("daemon.config", "daemon.net.config")),  # the config and the sections it composes
    ("control", ("daemon.control",)),
    ("runtime", ("daemon.runtime",)),
    ("net", ("daemon.net", "daemon.companion")),  # the network face and the process it runs in
    ("recording", ("daemon.recording",)),
    ("tools", ("daemon.experiments", "daemon.viz", "daemon.tune_report", "daemon.tune_plots", "daemon.demo",
               "daemon.install_service")),
    ("commands", ("daemon.app", "daemon.cli", "daemon.*.cli")),  # the composition root and the CLI
)


def modules(root: Path = ROOT) -> dict[str, Path]:
    out = {}
    for top in PACKAGES:
        for p in sorted((root / top).rglob("*.py")):
            parts = list(p.relative_to(root).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = p
    return out


def imports(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the project's modules it imports (anywhere in its body)."""

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    edges: dict[str, set[str]] = defaultdict(set)
    for m, p in mods.items():
        for node in ast.walk(ast.parse(p.read_text(), str(p))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: from the package of this module
                    base = m.split(".") if p.name == "__init__.py" else m.split(".")[:-1]
                    base = base[:len(base) - node.level + 1]
                    mod = ".".join([*base, *([node.module] if node.module else [])])
                else:
                    mod = node.module or ""
                # ``from pkg import sub`` imports the module pkg.sub; ``from pkg import name`` pkg itself
                targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in mods else mod for a in node.names]
            for t in targets:
                r = resolve(t)
                if r is not None and r != m and not m.startswith(r + "."):  # not one's own ancestor
                    edges[m].add(r)
    return edges


def unit_of(module: str) -> tuple[int, str]:
    """(floor number, the FLOORS entry that claims ``module``): the longest matching entry wins."""
    best: tuple[int, int, str] | None = None
    for i, (_, entries) in enumerate(FLOORS):
        for e in entries:
            hit = fnmatch.fnmatchcase(module, e) if "*" in e else (module == e or module.startswith(e + "."))
            weight = 1000 if "*" in e else len(e)  # a pattern (daemon.*.cli) beats any prefix
            if hit and (best is None or weight > best[0]):
                best = (weight, i, e)
    assert best is not None, f"{module} is on no floor: add it to FLOORS"
    return best[1], best[2]


def upward_arrows(edges: dict[str, set[str]]) -> list[str]:
    out = []
    for a, bs in sorted(edges.items()):
        for b in sorted(bs):
            (fa, _), (fb, _) = unit_of(a), unit_of(b)
            if fb > fa:
                out.append(f"{a} ({FLOORS[fa][0]}) -> {b} ({FLOORS[fb][0]})")
    return out


def circles(edges: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    nodes = sorted(set(edges) | {b for bs in edges.values() for b in bs})
    for start in nodes:
        if start in index:
            continue
        work = [(start, iter(sorted(edges.get(start, ()))))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(edges.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.append(w)
                    if w == v:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


def unit_edges(edges: dict[str, set[str]]) -> dict[str, set[str]]:
    """The same graph between FLOORS entries (``daemon.net``, ``daemon.*.cli``, ...)."""
    out: dict[str, set[str]] = defaultdict(set)
    for a, bs in edges.items():
        for b in bs:
            ua, ub = unit_of(a)[1], unit_of(b)[1]
            if ua != ub:
                out[ua].add(ub)
    return out


def test_every_module_is_on_a_floor_and_the_graph_is_real():
    mods = modules()
    edges = imports(mods)
    for m in mods:
        unit_of(m)
    # the parser sees the imports that matter (a guard against a test that checks an empty graph)
    assert "daemon.runtime.targets" in edges["daemon.runtime.control_socket"]
    assert {"daemon.runtime.face", "daemon.runtime.daemon"} <= edges["daemon.app"]  # function-local ones
    assert "daemon.net.service" in edges["daemon.companion.main"]  # the network face runs in the companion
    assert "hal" in edges["daemon.runtime.loop"]


def test_the_daemon_reaches_the_plant_only_through_hal():
    """daemon -> hal <- plant_emulator: not one daemon module imports plant_emulator (the design tools
    ask hal.plant_model(), the demo hal.spawn_emulator(), the experiments hal.open_backend)."""
    edges = imports(modules())
    offenders = sorted(f"{m} -> {t}" for m, ts in edges.items() if m.startswith("daemon")
                       for t in ts if t.startswith("plant_emulator"))
    assert not offenders, offenders


def test_no_import_runs_up_a_floor():
    assert upward_arrows(imports(modules())) == []


def test_no_import_circle_between_modules():
    assert circles(imports(modules())) == []


def test_no_import_circle_between_packages():
    assert circles(unit_edges(imports(modules()))) == []


def test_the_checks_catch_an_arrow_up_and_a_circle():
    edges = imports(modules())
    edges["daemon.control.axis"].add("daemon.net.service")       # control -> net: up two floors
    edges["daemon.runtime.targets"].add("daemon.runtime.requests")  # requests -> targets already
    assert upward_arrows(edges) == ["daemon.control.axis (control) -> daemon.net.service (net)"]
    assert ["daemon.runtime.requests", "daemon.runtime.targets"] in circles(edges)
    assert unit_of("daemon.net.config")[1] == "daemon.net.config" and unit_of("daemon.net.cli")[0] == len(FLOORS) - 1
