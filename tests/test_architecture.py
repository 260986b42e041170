"""The package's shape, read from its source with ``ast``: no import cycle, physics below the
run layer (no case, io, run or CLI imports; no printing, no files written), the shared base
modules below everything, and module sizes."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "pfemdem_fenicsx"
NAME = "pfemdem_fenicsx"

#: the physics: they receive arrays, dataclasses and a communicator, and return results
PHYSICS = ("pfem", "dem", "fluid", "coupling", "forms")
#: what the physics must not import: the case loader, the outputs, the run layer, the CLI
ABOVE_PHYSICS = ("case", "io", "run", "cli", "analysis")
#: the base every layer may use; it imports no other part of the package
BASE = ("errors", "tags", "timing", "kernels", "params")
#: calls that write a file (or print) and so belong to the run layer
WRITERS = {"print", "write_text", "write_bytes", "savez", "savez_compressed", "save",
           "savefig", "to_csv", "dump"}  # fmt: skip
MAX_LINES, MAX_RUN_LINES = 500, 300


def module_files() -> dict[str, Path]:
    """Dotted module name -> file, ``forms/`` under ``pfemdem_fenicsx.forms`` as installed."""
    out = {}
    for base, prefix in ((PKG, [NAME]), (ROOT / "forms", [NAME, "forms"])):
        for p in sorted(base.rglob("*.py")):
            parts = [*prefix, *p.relative_to(base).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = p
    return out


MODULES = module_files()


def imports_of(name: str, path: Path) -> set[str]:
    """The package's modules that ``name`` imports, at any depth of its code (a function-local
    import is an edge too). ``from pkg import sub`` counts as importing the submodule."""
    tree = ast.parse(path.read_text())
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, *([base] if base else [])])
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base
                       for a in node.names]  # fmt: skip
        else:
            continue
        for t in targets:
            while t and t not in MODULES:
                t = t.rpartition(".")[0]
            if t and t != name and t.startswith(NAME):
                out.add(t)
    return out


GRAPH = {name: imports_of(name, path) for name, path in MODULES.items()}


def part(name: str) -> str:
    """The package part a module belongs to: ``pfem``, ``run``, ``io``, ... (the root: '')."""
    rest = name.removeprefix(NAME).lstrip(".")
    return rest.split(".")[0]


def test_no_import_cycle():
    """Depth-first search over the import graph; any back edge is a cycle."""
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for d in sorted(GRAPH[m]):
            if state.get(d) == 1:
                cycles.append([*stack[stack.index(d) :], d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_physics_stays_below_the_run_layer():
    bad = [f"{m} imports {d}" for m, deps in GRAPH.items() if part(m) in PHYSICS
           for d in sorted(deps) if part(d) in ABOVE_PHYSICS]  # fmt: skip
    assert not bad, "\n".join(bad)


def test_base_modules_import_no_other_part():
    bad = [f"{m} imports {d}" for m, deps in GRAPH.items() if part(m) in BASE
           for d in sorted(deps) if part(d) not in BASE]  # fmt: skip
    assert not bad, "\n".join(bad)


def test_physics_neither_prints_nor_writes_files():
    bad = []
    for m, path in MODULES.items():
        if part(m) not in PHYSICS:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            called = (
                f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            )
            mode = [a.value for a in node.args[1:2] if isinstance(a, ast.Constant)]
            mode += [k.value.value for k in node.keywords
                     if k.arg == "mode" and isinstance(k.value, ast.Constant)]  # fmt: skip
            writes_open = called == "open" and any(set("wax") & set(str(v)) for v in mode)
            if called in WRITERS or writes_open:
                bad.append(f"{path.relative_to(ROOT)}:{node.lineno}: {called}()")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("limit_name", ["any module", "run/"])
def test_module_sizes(limit_name):
    too_big = []
    for m, path in MODULES.items():
        n = len(path.read_text().splitlines())
        limit = MAX_RUN_LINES if part(m) == "run" else MAX_LINES
        if limit_name == "run/" and part(m) != "run":
            continue
        if n > limit:
            too_big.append(f"{path.relative_to(ROOT)}: {n} lines (at most {limit})")
    assert not too_big, "\n".join(too_big)


def test_the_graph_sees_the_package():
    """The checks above read real imports: the loop imports the phases, the exchange the
    overlaps, and no module outside the package is in the graph."""
    assert f"{NAME}.coupling.overlaps" in GRAPH[f"{NAME}.coupling.exchange"]
    assert f"{NAME}.run.cloud" in GRAPH[f"{NAME}.run.loop"]
    assert any(part(d) == "pfem" for d in GRAPH[f"{NAME}.run.cloud"])
    assert all(d.startswith(NAME) for deps in GRAPH.values() for d in deps)


def test_the_loop_is_short_and_docs_pfem_shows_it_as_it_stands():
    """``run_pfem`` is at most 40 lines, and docs/pfem.md quotes its body verbatim beside
    Figure 4."""
    path = MODULES[f"{NAME}.run.loop"]
    source = path.read_text()
    (fn,) = [n for n in ast.parse(source).body
             if isinstance(n, ast.FunctionDef) and n.name == "run_pfem"]  # fmt: skip
    assert fn.end_lineno - fn.lineno + 1 <= 40
    lines = source.splitlines()[fn.body[1].lineno - 1 : fn.end_lineno]  # after the docstring
    body = "\n".join(line[4:] for line in lines)
    assert body in (ROOT / "docs" / "pfem.md").read_text()
