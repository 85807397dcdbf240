"""The package's shape (docs/architecture.md): its imports point one way, down the layers, with no
cycle and no import hidden inside a function. Read from the source (ast), so a test run that never
executes a module still checks it."""
from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "designopt"

#: the layers, lowest first: a module may import its own layer and those below, never above
LAYERS = (
    ("designopt.version", "designopt.errors", "designopt.schema", "designopt.units"),
    ("designopt.engine",),
    ("designopt.model",),
    ("designopt.config", "designopt.design_terms", "designopt.study_config", "designopt.symbolic"),
    ("designopt.simulation",),
    ("designopt.io",),
    ("designopt.problems",),
    ("designopt.api",),
    ("designopt.cli", "designopt.__main__"),
    ("designopt",),   # the package itself: the library API, re-exported
)


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def layer(module: str) -> int:
    best = None
    for i, names in enumerate(LAYERS):
        for name in names:
            if module == name or module.startswith(name + "."):
                if best is None or len(name) > best[1]:
                    best = (i, len(name))
    assert best is not None, f"{module} is in no layer of tests/test_architecture.py"
    return best[0]


def imports(path: Path):
    """(imported designopt module, line, at module level) of every import in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top = {id(node) for node in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module == "designopt":
            yield "designopt", node.lineno, id(node) in top   # the package itself runs: the library API
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "designopt":
            for alias in node.names:   # `from designopt.io import plots` imports the module designopt.io.plots
                sub = f"{node.module}.{alias.name}"
                target = sub if (PACKAGE.parent / (sub.replace(".", "/") + ".py")).exists() or \
                    (PACKAGE.parent / sub.replace(".", "/")).is_dir() else node.module
                yield target, node.lineno, id(node) in top
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "designopt":
                    yield alias.name, node.lineno, id(node) in top


def graph() -> dict:
    return {module_name(p): list(imports(p)) for p in sorted(PACKAGE.rglob("*.py"))}


def test_imports_point_down_the_layers():
    upward = [f"{m} (layer {layer(m)}) imports {t} (layer {layer(t)}) at line {line}"
              for m, edges in graph().items() for t, line, _ in edges if t != m and layer(t) > layer(m)]
    assert not upward, "\n".join(upward)


def test_no_import_cycle():
    edges = {m: {t for t, _, _ in e if t != m} for m, e in graph().items()}
    state, stack, cycles = {}, [], []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for t in sorted(edges.get(m, ())):
            if state.get(t) == "open":
                cycles.append(" -> ".join(stack[stack.index(t):] + [t]))
            elif t not in state:
                visit(t)
        stack.pop()
        state[m] = "done"

    for m in sorted(edges):
        if m not in state:
            visit(m)
    assert not cycles, "\n".join(cycles)


def test_no_import_inside_a_function():
    """designopt's own modules are imported at the top of a module (optional third-party
    dependencies, such as SALib or Dask, may be imported where they are used)."""
    hidden = [f"{m}:{line} imports {t} inside a function" for m, edges in graph().items()
              for t, line, at_top in edges if not at_top]
    assert not hidden, "\n".join(hidden)


def test_the_test_knows_every_module_and_the_layers_hold_them():
    modules = graph()
    assert {"designopt.engine.hybrid", "designopt.simulation.robot_run", "designopt.io.rundir",
            "designopt.problems.solve", "designopt.cli.main"} <= set(modules)
    assert all(layer(m) is not None for m in modules)
    # an upward import is caught: the check itself can fail
    assert layer("designopt.problems.optimize") > layer("designopt.simulation.robot_run") > layer("designopt.model.robot")


#: a function longer than this states why in its docstring, in a paragraph that starts "Long:"
MAX_FUNCTION_LINES = 80


def long_functions(max_lines: int = MAX_FUNCTION_LINES) -> list[str]:
    """Every function over ``max_lines`` lines whose docstring gives no "Long:" reason."""
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                doc = ast.get_docstring(node) or ""
                if lines > max_lines and not any(p.lstrip().startswith("Long:") for p in doc.split("\n\n")):
                    out.append(f"{module_name(path)}.{node.name} (line {node.lineno}): {lines} lines")
    return out


def test_no_function_over_80_lines_without_its_reason():
    long = long_functions()
    assert not long, "split these, or say why each is long in a 'Long:' paragraph of its docstring:\n" + "\n".join(long)
    # the check can fail: at 20 lines, many functions are over it and give no reason
    assert len(long_functions(20)) > 10
