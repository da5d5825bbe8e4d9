"""The package's imports, those inside functions included, form layers without cycles, and the module
diagram of docs/architecture.md is the one the imports give (docs/architecture.py holds the walk, the layers
and the diagram).

Each module belongs to one layer (lowest first: base, physics, control, fmi, cosim, analysis, api,
execution, procedures, cli); a module may import from its own layer and from the layers below, never from one
above.
The FMUs carry the lower layers, so an upward import would drag the analysis (numpy, scipy, matplotlib)
into every host.
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

import evesc

_SPEC = importlib.util.spec_from_file_location(
    "architecture", Path(__file__).resolve().parents[1] / "docs" / "architecture.py")
architecture = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(architecture)

PACKAGE = Path(evesc.__file__).resolve().parent
LAYERS = architecture.LAYERS


def test_the_walk_reads_the_installed_package():
    assert PACKAGE == architecture.PACKAGE


def test_the_walk_sees_imports_inside_functions():
    # api imports the master only inside run(): a walk of the top level alone would miss it.
    assert "cosim.master" in architecture.imports_of("api") and "cosim.monolithic" in architecture.imports_of("api")


def test_every_module_has_a_layer():
    for name in architecture.module_names():
        architecture.layer_of(name)


def test_no_import_reaches_up_a_layer():
    layer_of = architecture.layer_of
    upward = [f"{module} ({LAYERS[layer_of(module)][0]}) imports {dep} ({LAYERS[layer_of(dep)][0]})"
              for module, deps in architecture.graph().items() for dep in sorted(deps)
              if layer_of(dep) > layer_of(module)]
    assert not upward, "imports from a lower layer to a higher one:\n  " + "\n  ".join(upward)


def test_no_import_cycle():
    assert not architecture.cycles(architecture.graph()), "import cycles"


def test_the_cycle_finder_finds_a_cycle():
    assert architecture.cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert architecture.cycles({"a": {"b"}, "b": set()}) == []


def test_the_architecture_page_shows_the_generated_diagram():
    shown = architecture.shown_diagram(architecture.DIAGRAM_PAGE.read_text())
    assert shown == architecture.diagram(), \
        "the module diagram of docs/architecture.md is stale: python3 docs/architecture.py --write"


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
    source = architecture.source_of(module)[0].read_text()
    tree = ast.parse(source)
    return {node.name: node for node in tree.body if isinstance(node, (ast.FunctionDef, ast.ClassDef))}, source


# The master reads like the FMI sequence, each coupling is one screen.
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
