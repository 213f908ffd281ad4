"""The house's shape: imports run one way, no cycle, commands apart from their work.

The rules of docs/architecture.md, checked on the sources (every ``import`` of a
``doa_daemon`` module, at module level or inside a function):

- nothing imports a command line (:mod:`doa_daemon.cli`, :mod:`doa_daemon.commands`)
  but the command line itself;
- the pipeline imports no I/O, wiring or simulation, and a stage never another stage;
- the production path (core, daemon, replay, px4, stream, the parser) imports neither
  the simulation nor the evaluation;
- no cycle among modules;
- building the command line imports neither numpy nor Numba.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "doa_daemon"
STAGES = ("pipeline.detection", "pipeline.tracking", "pipeline.avoidance")


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def _nodes(tree: ast.AST):
    """Every node but those under ``if TYPE_CHECKING:`` (an annotation's import is no
    import at run time)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if (isinstance(child, ast.If) and isinstance(child.test, ast.Name)
                    and child.test.id == "TYPE_CHECKING"):
                stack.extend(child.orelse)
                continue
            stack.append(child)


def _imports(path: Path, package: str) -> set[str]:
    """The doa_daemon modules ``path`` imports (names inside the package, no prefix)."""
    out: set[str] = set()
    for node in _nodes(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                mod = ".".join(["doa_daemon", *base, *( [node.module] if node.module else [])])
            else:
                mod = node.module or ""
            names = [mod] + [f"{mod}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            if name.startswith("doa_daemon."):
                out.add(name.removeprefix("doa_daemon."))
    return out


def _graph() -> dict[str, set[str]]:
    modules = {_module_name(p): p for p in PACKAGE.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        # keep the names that are modules (``from m import function`` names m)
        graph[name] = {i for i in _imports(path, package) if i in modules and i != name}
    return graph


GRAPH = _graph()


def _under(module: str, *prefixes: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in prefixes)


def test_the_graph_is_read() -> None:
    assert {"pipeline.detection", "pipeline.tracking", "pipeline.avoidance"} <= GRAPH[
        "pipeline.chain"]
    assert "pipeline.tracking.kalman" in GRAPH["pipeline.tracking.imm"]


def test_nothing_imports_a_command_line_but_the_command_line() -> None:
    wrong = sorted((m, i) for m, deps in GRAPH.items() for i in deps
                   if _under(i, "cli", "commands") and not _under(m, "cli", "commands",
                                                                   "__main__"))
    assert not wrong, wrong


def test_the_pipeline_imports_only_the_pipeline_and_the_configuration() -> None:
    allowed = ("pipeline", "config", "errors", "_numba_cache", "_numba_policy")
    wrong = sorted((m, i) for m, deps in GRAPH.items() if _under(m, "pipeline")
                   for i in deps if not _under(i, *allowed))
    assert not wrong, wrong


@pytest.mark.parametrize("stage", STAGES)
def test_a_stage_never_imports_another_stage(stage: str) -> None:
    others = [s for s in STAGES if s != stage]
    wrong = sorted((m, i) for m, deps in GRAPH.items() if _under(m, stage)
                   for i in deps if _under(i, *others))
    assert not wrong, wrong


def test_the_production_path_imports_no_simulation_and_no_evaluation() -> None:
    production = ("core", "daemon", "replay", "px4", "stream", "radar_tlv", "pipeline",
                  "recording", "telemetry", "clock", "logs")
    wrong = sorted((m, i) for m, deps in GRAPH.items() if _under(m, *production)
                   for i in deps if _under(i, "sim", "evaluation"))
    assert not wrong, wrong


def test_no_import_cycle() -> None:
    # Tarjan's strongly connected components; a package's __init__ importing its own
    # modules (its public API) is no cycle of the house, so parent packages are left out
    graph = {m: {i for i in deps if not m.startswith(i + ".")} for m, deps in GRAPH.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, cycles


def test_building_the_command_line_imports_no_numpy() -> None:
    code = ("import sys; from doa_daemon.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('numpy', 'numba', 'serial', 'pymavlink') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
