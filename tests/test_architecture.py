"""The package's imports, those inside functions included, form layers without cycles.

Each module belongs to one layer (LAYERS, lowest first); a module may import from its own layer and from
the layers below, never from one above, and the import graph between modules has no cycle. The FMUs carry
the lower layers, so an upward import would drag the analysis (numpy, scipy, matplotlib) into every host.
"""

from __future__ import annotations

import ast
from pathlib import Path

import evesc

PACKAGE = Path(evesc.__file__).resolve().parent

# Lowest first: the package's folders (and its top-level modules). A module is named by its dotted path
# inside the package ("cosim.master") and belongs to the layer of its first part.
LAYERS: tuple[tuple[str, frozenset[str]], ...] = (
    ("base", frozenset({"__init__", "native", "support"})),
    ("physics", frozenset({"physics"})),
    ("control", frozenset({"control"})),
    ("fmi", frozenset({"fmi"})),
    ("cosim", frozenset({"cosim"})),
    ("analysis", frozenset({"analysis"})),
    ("api", frozenset({"api"})),
    ("procedures", frozenset({"procedures"})),
    ("cli", frozenset({"cli"})),
)

# Cycles known today, each to be removed by the step of the redesign (issue 14) that names it; an entry
# that is no longer a cycle fails the test, so this list can only shrink.
KNOWN_CYCLES: frozenset[frozenset[str]] = frozenset()


def module_names() -> list[str]:
    names = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if "_native" in path.parts:
            continue
        parts = path.relative_to(PACKAGE).with_suffix("").parts
        names.append(".".join(parts[:-1]) if parts[-1] == "__init__" and len(parts) > 1 else ".".join(parts))
    return names


def imports_of(module: str) -> set[str]:
    """The package modules `module` imports, anywhere in its body (a function's imports too)."""
    parts = module.split(".")
    path = PACKAGE.joinpath(*parts).with_suffix(".py")
    package = parts[:-1]
    if not path.exists():
        path = PACKAGE.joinpath(*parts, "__init__.py")
        package = parts
    known = set(module_names())
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[:len(package) - (node.level - 1)] if node.level > 1 else package
                stem = [*base, *(node.module.split(".") if node.module else [])]
            elif node.module and node.module.split(".")[0] == "evesc":
                stem = node.module.split(".")[1:]
            else:
                continue
            for alias in node.names:
                candidate = ".".join([*stem, alias.name])
                found.add(candidate if candidate in known else ".".join(stem) or "__init__")
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("evesc."):
                    found.add(alias.name.removeprefix("evesc."))
    return {name for name in found if name != module}


def layer_of(module: str) -> int:
    for rank, (_, members) in enumerate(LAYERS):
        if module.split(".")[0] in members:
            return rank
    raise AssertionError(f"module {module} has no layer: add it to LAYERS in {__file__}")


def graph() -> dict[str, set[str]]:
    return {name: imports_of(name) for name in module_names()}


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in edges.get(node, ()):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(edges):
        if node not in index:
            visit(node)
    return found


def test_the_walk_sees_imports_inside_functions():
    # api imports the master only inside run(): a walk of the top level alone would miss it.
    assert "cosim.master" in imports_of("api") and "cosim.monolithic" in imports_of("api")


def test_every_module_has_a_layer():
    for name in module_names():
        layer_of(name)


def test_no_import_reaches_up_a_layer():
    upward = [f"{module} ({LAYERS[layer_of(module)][0]}) imports {dep} ({LAYERS[layer_of(dep)][0]})"
              for module, deps in graph().items() for dep in sorted(deps) if layer_of(dep) > layer_of(module)]
    assert not upward, "imports from a lower layer to a higher one:\n  " + "\n  ".join(upward)


def test_no_import_cycle():
    found = [frozenset(c) for c in cycles(graph())]
    new = [sorted(c) for c in found if c not in KNOWN_CYCLES]
    assert not new, f"import cycles: {new}"
    gone = [sorted(c) for c in KNOWN_CYCLES if c not in found]
    assert not gone, f"no longer cycles, remove them from KNOWN_CYCLES: {gone}"


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def code_lines(node: ast.AST, source: str) -> int:
    """Lines of a function or class that hold code: no blank lines, comments or docstrings."""
    lines = source.splitlines()[node.lineno - 1:node.end_lineno]
    docstrings = set()
    for inner in ast.walk(node):
        body = getattr(inner, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr) \
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str):
            docstrings.update(range(body[0].lineno, body[0].end_lineno + 1))
    return sum(1 for number, line in enumerate(lines, node.lineno)
               if line.strip() and not line.strip().startswith("#") and number not in docstrings)


def definitions(module: str) -> tuple[dict[str, ast.AST], str]:
    source = PACKAGE.joinpath(*module.split(".")).with_suffix(".py").read_text()
    tree = ast.parse(source)
    return {node.name: node for node in tree.body if isinstance(node, (ast.FunctionDef, ast.ClassDef))}, source


# The master reads like the FMI sequence, each coupling is one screen (issue 14).
MAX_LINES = 40


def test_simulate_and_each_coupling_fit_in_forty_lines():
    found = {}
    for module, names in (("cosim.master", ("simulate",)),
                          ("cosim.coupling", ("GaussSeidel", "Jacobi", "AdaptiveStep"))):
        defs, source = definitions(module)
        for name in names:
            found[f"{module}.{name}"] = code_lines(defs[name], source)
    too_long = {name: count for name, count in found.items() if count > MAX_LINES}
    assert not too_long, f"more than {MAX_LINES} lines of code: {too_long}"


def test_the_line_count_skips_docstrings_and_comments():
    source = 'def f():\n    """doc\n    more"""\n    # why\n\n    return 1\n'
    assert code_lines(ast.parse(source).body[0], source) == 2
