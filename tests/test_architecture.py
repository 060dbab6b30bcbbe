"""The package's shape: imports point down the layers, no cycles, modules and functions stay small.

Layers, bottom to top (a module may import its own layer and the ones below):

    core, sim (no project imports) | config | envs | learn | adapt | pipeline | analysis | report | run | bench | api | cli

Function-level imports count too: hiding an upward import inside a function is still one.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "bullet_transfer"
RANK = {"core": 0, "sim": 0, "config": 1, "envs": 2, "learn": 3, "adapt": 4, "pipeline": 5, "analysis": 6,
        "report": 7, "run": 8, "bench": 9, "api": 10, "cli": 11}
MAX_MODULE_LINES, MAX_FUNCTION_LINES = 400, 80


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(path: Path, module: str) -> set[str]:
    """Project modules ``module`` imports anywhere in its file (relative imports resolved)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.add(target)
            found |= {f"{target}.{a.name}" for a in node.names}  # `from pkg import module`
    return {m for m in found if m == "bullet_transfer" or m.startswith("bullet_transfer.")}


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {m: {t for t in _imports(p, m) if t in mods and t != m} for m, p in mods.items()}


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None  # None: the package root


def test_no_module_imports_a_layer_above_it():
    upward = []
    for mod, targets in _graph().items():
        layer = _layer(mod)
        if layer is None or layer not in RANK:  # the package root registers the env; data packages
            continue
        for t in targets:
            tl = _layer(t)
            if tl is not None and tl in RANK and RANK[tl] > RANK[layer]:
                upward.append(f"{mod} -> {t}")
    assert not upward, "imports that point up the layers:\n" + "\n".join(sorted(upward))


def test_sim_and_core_import_no_project_module():
    graph = _graph()
    bad = [f"{m} -> {t}" for m, ts in graph.items() if _layer(m) in ("sim", "core")
           for t in ts if _layer(t) not in (_layer(m),)]
    assert not bad, bad


def test_learn_imports_nothing_from_the_layers_that_use_it():
    graph = _graph()
    bad = [f"{m} -> {t}" for m, ts in graph.items() if _layer(m) == "learn"
           for t in ts if _layer(t) in ("adapt", "pipeline", "analysis", "report", "run", "api", "cli")]
    assert not bad, bad


def test_no_import_cycles():
    graph = _graph()
    # Tarjan's strongly connected components: a component of more than one module is a cycle.
    index, low, stack, on_stack, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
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
            # the root package importing its own subpackages is how Python packages work
            comp = [c for c in comp if c != "bullet_transfer"]
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


@pytest.mark.parametrize("module", sorted(_modules()))
def test_modules_and_functions_stay_small(module):
    path = _modules()[module]
    text = path.read_text(encoding="utf-8")
    assert len(text.splitlines()) <= MAX_MODULE_LINES, f"{module}: {len(text.splitlines())} lines"
    long = [f"{n.name}: {n.end_lineno - n.lineno + 1} lines" for n in ast.walk(ast.parse(text))
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))
            and n.end_lineno - n.lineno + 1 > MAX_FUNCTION_LINES]
    assert not long, f"{module}: {long}"


def test_the_walker_sees_function_level_and_relative_imports(tmp_path):
    """The checks above would pass vacuously if the walker missed imports: prove it finds them."""
    src = tmp_path / "mod.py"
    src.write_text("from .world import X\n\ndef f():\n    from bullet_transfer.run import runner\n")
    found = _imports(src, "bullet_transfer.sim.mod")
    assert "bullet_transfer.sim.world" in found and "bullet_transfer.run.runner" in found
