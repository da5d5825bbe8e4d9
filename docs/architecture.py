"""evesc's architecture from its imports: the layers, the import graph, and the module diagram of docs/architecture.md.

    python3 docs/architecture.py            # print the diagram (Mermaid)
    python3 docs/architecture.py --write    # put it into docs/architecture.md, between the markers

The package's imports are read with ast, those inside functions included. Each module belongs to one layer
(LAYERS, lowest first, by its folder); tests/test_architecture.py checks that no import reaches up a layer,
that the graph has no cycle and that the diagram in docs/architecture.md is this one.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]
PACKAGE = REPOSITORY / "fmu_src" / "evesc"
DIAGRAM_PAGE = REPOSITORY / "docs" / "architecture.md"
BEGIN, END = "<!-- module diagram: docs/architecture.py --write -->", "<!-- end of module diagram -->"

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
    ("execution", frozenset({"execution"})),
    ("procedures", frozenset({"procedures"})),
    ("cli", frozenset({"cli"})),
)


def module_names(package: Path = PACKAGE) -> list[str]:
    """Every module of the package by its dotted name inside it; a subpackage by its own name."""
    names = []
    for path in sorted(package.rglob("*.py")):
        if "_native" in path.parts:
            continue
        parts = path.relative_to(package).with_suffix("").parts
        names.append(".".join(parts[:-1]) if parts[-1] == "__init__" and len(parts) > 1 else ".".join(parts))
    return names


def source_of(module: str, package: Path = PACKAGE) -> tuple[Path, list[str]]:
    """The module's file and the package it sits in (for relative imports)."""
    parts = module.split(".")
    path = package.joinpath(*parts).with_suffix(".py")
    if path.exists() or module == "__init__":
        return (package / "__init__.py" if module == "__init__" else path), ([] if module == "__init__" else parts[:-1])
    return package.joinpath(*parts, "__init__.py"), parts


def imports_of(module: str, package: Path = PACKAGE) -> set[str]:
    """The package modules `module` imports, anywhere in its body (a function's imports too)."""
    path, inside = source_of(module, package)
    known = set(module_names(package))
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = inside[:len(inside) - (node.level - 1)]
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


def graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    return {name: imports_of(name, package) for name in module_names(package)}


def layer_of(module: str) -> int:
    for rank, (_, members) in enumerate(LAYERS):
        if module.split(".")[0] in members:
            return rank
    raise LookupError(f"module {module} has no layer: add its folder to LAYERS in {__file__}")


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
        for nxt in sorted(edges.get(node, ())):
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


def group_of(module: str) -> str:
    """The diagram's box of a module: its folder, or itself at the top level (the package's own __init__
    goes with the base folders)."""
    first = module.split(".")[0]
    return "native" if first == "__init__" else first


def diagram(package: Path = PACKAGE) -> str:
    """A Mermaid flowchart: one box per folder (its modules listed), an arrow where one imports from another,
    the layers from the top (cli) down."""
    edges = graph(package)
    members: dict[str, list[str]] = {}
    for module in edges:
        if module != "__init__":
            members.setdefault(group_of(module), []).append(module.split(".")[-1] if "." in module else module)
    arrows = sorted({(group_of(a), group_of(b)) for a, deps in edges.items() for b in deps
                     if group_of(a) != group_of(b)})
    order = sorted(members, key=lambda g: (-layer_of(g), g))
    lines = ["```mermaid", "flowchart TD"]
    for group in order:
        inner = sorted(m for m in members[group] if m != group)
        label = f"{group}/" if inner else f"{group}.py"
        if inner:
            label += "<br/>" + "<br/>".join(", ".join(inner[i:i + 4]) for i in range(0, len(inner), 4))
        lines.append(f'    {group}["{label}"]')
    lines += [f"    {a} --> {b}" for a, b in sorted(arrows, key=lambda e: (order.index(e[0]), order.index(e[1])))]
    lines.append("```")
    return "\n".join(lines)


def shown_diagram(text: str) -> str | None:
    """The diagram between the page's markers, or None."""
    if BEGIN not in text or END not in text:
        return None
    return text.split(BEGIN, 1)[1].split(END, 1)[0].strip()


def write_readme() -> None:
    text = DIAGRAM_PAGE.read_text()
    if shown_diagram(text) is None:
        sys.exit(f"{DIAGRAM_PAGE}: no markers {BEGIN} ... {END}")
    head, rest = text.split(BEGIN, 1)
    tail = rest.split(END, 1)[1]
    DIAGRAM_PAGE.write_text(f"{head}{BEGIN}\n{diagram()}\n{END}{tail}")


if __name__ == "__main__":
    if sys.argv[1:] == ["--write"]:
        write_readme()
        print(f"wrote the module diagram into {DIAGRAM_PAGE}")
    else:
        print(diagram())
