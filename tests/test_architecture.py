"""The package's shape, read from its source with ``ast`` (nothing is imported, so this
runs in well under a second): the import graph of ballbeam_mjx's modules has no cycle;
no library module (anything outside ballbeam_mjx/experiments/ but the command line, the
entry point that dispatches to the jobs) imports a job; no function is over MAX_LINES
lines; and every import inside a function says on its line, or the line before, why it
is there (start-up time of the command line, an optional dependency...)."""

from __future__ import annotations

import ast
import functools
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent  # nothing of the package is imported
PACKAGE = REPO_ROOT / "ballbeam_mjx"
JOBS = "ballbeam_mjx.experiments"
# The command line composes the jobs: it is the one module outside experiments/ that may
# import them (python -m ballbeam_mjx runs __main__, which runs cli.main).
ENTRY = {"ballbeam_mjx.cli", "ballbeam_mjx.__main__"}
MAX_LINES = 60
# Functions over MAX_LINES allowed, each with why (none now).
LONG_ALLOWED: set = set()
# Imports inside functions allowed without a reason on their line: (file, function) pairs
# (none now).
UNEXPLAINED_ALLOWED: set = set()


def _modules() -> dict[str, Path]:
    """{dotted name: path} of every module of the package (a package as its __init__)."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(REPO_ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()
TREES = {name: ast.parse(path.read_text(), str(path)) for name, path in MODULES.items()}


def _rel(path: Path) -> str:
    return path.relative_to(REPO_ROOT).as_posix()


def _resolve(module: str, node: ast.AST) -> list[str]:
    """The package's modules an import statement in ``module`` loads (absolute and
    relative; ``from pkg import name`` is the module pkg.name where one exists)."""
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    else:
        base = node.module or ""
        if node.level:
            pkg = module.split(".") if MODULES[module].name == "__init__.py" else module.split(".")[:-1]
            pkg = pkg[:len(pkg) - (node.level - 1)]
            base = ".".join(pkg + ([base] if base else []))
        names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
    found = []
    for name in names:
        while name and name not in MODULES:  # import a.b.c of a module a.b: a.b
            name = name.rpartition(".")[0]
        if name and name != module:
            found.append(name)
    return found


@functools.lru_cache(maxsize=None)
def _type_only(tree: ast.AST) -> set:
    """The imports under ``if TYPE_CHECKING:``: for annotations only, never executed."""
    return {id(n) for block in ast.walk(tree) if isinstance(block, ast.If)
            and getattr(block.test, "id", getattr(block.test, "attr", None)) == "TYPE_CHECKING"
            for n in ast.walk(block) if isinstance(n, (ast.Import, ast.ImportFrom))}


def import_graph() -> dict[str, set[str]]:
    """{module: the package's modules it imports}, at module level and inside functions
    (not the annotation-only imports under TYPE_CHECKING, which never run)."""
    graph = {m: set() for m in MODULES}
    for module, tree in TREES.items():
        skip = _type_only(tree)
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)) and id(node) not in skip:
                graph[module].update(_resolve(module, node))
    return graph


def find_cycle(graph: dict[str, set[str]]):
    """One import cycle as a list of modules (first == last), or None."""
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for n in sorted(graph[m]):
            if state.get(n) == "open":
                return stack[stack.index(n):] + [n]
            if n not in state:
                cycle = visit(n)
                if cycle:
                    return cycle
        state[m] = "done"
        stack.pop()
        return None

    for m in sorted(graph):
        if m not in state:
            cycle = visit(m)
            if cycle:
                return cycle
    return None


def _functions(tree: ast.AST):
    """Every function and method (nested ones too) with the name of its outermost function."""
    def walk(node, outer):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                yield child, outer or child.name
                yield from walk(child, outer or child.name)
            else:
                yield from walk(child, outer)
    yield from walk(tree, None)


def _says_why(text: str) -> bool:
    """Whether a comment (after its #) has words in it: a bare ``# noqa`` says no reason."""
    return any(c.isalpha() for c in text.split("#", 1)[1].split("noqa")[0])


def _explained(lines: list[str], node: ast.AST) -> bool:
    """A comment on the import's own lines (an import holds no string, so a # there is a
    comment) or a comment line just above it."""
    own = [line for line in lines[node.lineno - 1:node.end_lineno] if "#" in line]
    above = lines[node.lineno - 2].strip() if node.lineno > 1 else ""
    return any(_says_why(line) for line in own) or (above.startswith("#") and _says_why(above))


def test_the_graph_sees_relative_and_function_level_imports():
    graph = import_graph()
    assert "ballbeam_mjx.evaluate" in graph["ballbeam_mjx.experiments.train"]  # from ..evaluate
    assert "ballbeam_mjx.training" in graph["ballbeam_mjx.cli"]  # inside a function
    assert "ballbeam_mjx.control.pid" in graph["ballbeam_mjx.design.pid_search"]  # from ..control import pid
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_the_library_does_not_import_the_jobs():
    bad = sorted(f"{m} imports {n}" for m, deps in import_graph().items()
                 if not m.startswith(JOBS) and m not in ENTRY
                 for n in deps if n.startswith(JOBS))
    assert not bad, bad


def test_no_function_over_max_lines():
    long = []
    for module, tree in TREES.items():
        for fn, _ in _functions(tree):
            n = fn.end_lineno - fn.lineno + 1
            where = f"{_rel(MODULES[module])}::{fn.name}"
            if n > MAX_LINES and where not in LONG_ALLOWED:
                long.append(f"{where} ({n} lines)")
    assert not long, long


def _function_imports(tree: ast.AST):
    """(outermost function, import statement) for every import inside a function."""
    for fn, outer in _functions(tree):
        if fn.name != outer:
            continue  # a nested function's imports are its outer function's
        for node in ast.walk(fn):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                yield outer, node


def test_every_import_inside_a_function_says_why():
    """A comment on the import's lines or the line before; a run of imports on consecutive
    lines shares the comment above its first."""
    bare = []
    for module, tree in TREES.items():
        path, found = MODULES[module], sorted(_function_imports(tree), key=lambda x: x[1].lineno)
        lines, explained_to = path.read_text().splitlines() if found else [], -1
        for outer, node in found:
            if _explained(lines, node) or node.lineno == explained_to + 1:
                explained_to = node.end_lineno
            elif (_rel(path), outer) not in UNEXPLAINED_ALLOWED:
                bare.append(f"{_rel(path)}:{node.lineno} in {outer}")
    assert not bare, bare


def test_no_two_modules_share_a_file_name():
    """One name, one thing: ``lqr`` or ``sensing`` names one module, so an import or a
    traceback never leaves a reader guessing which (packages' __init__ files aside)."""
    seen: dict[str, list[str]] = {}
    for name, path in MODULES.items():
        if path.name != "__init__.py":
            seen.setdefault(path.name, []).append(name)
    shared = {f: ms for f, ms in seen.items() if len(ms) > 1}
    assert not shared, shared
