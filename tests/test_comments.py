"""Comments and docstrings say why, not when (CONTRIBUTING.md): no ticket numbers, no rounds or sessions of
work, no commit hashes as history and no measured timings in the code. Those belong in benchmarks/NOTES.md
and in commit bodies, where they stay true; in the code they go stale with the next machine or change.

Physics units stay: a time constant in ms or a share in % is a fact of the model, not a measurement.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# What tells when a text was written rather than why the code is so.
HISTORY = {
    "a ticket number": re.compile(r"\b[Ii]ssues? \d+|(?<![\w&])#\d+\b"),
    "a round of work": re.compile(r"\b(first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth) rounds?\b",
                                  re.I),
    "a session of work": re.compile(r"\b(this|previous|next|one|earlier|last) session\b|\bsession \d", re.I),
    "a commit hash": re.compile(r"\b(?=[0-9a-f]*[0-9])(?=[0-9a-f]*[a-f])[0-9a-f]{7,40}\b"),
}
# A measured figure: a timing in microseconds, a speed-up, an instruction count.
FIGURES = {
    "a timing": re.compile(r"\d(\.\d+)? ?(us|µs)\b"),
    "a speed-up": re.compile(r"\d(\.\d+)? ?(x|times) (faster|slower)\b|\bspeed-?up of \d", re.I),
    "an instruction count": re.compile(r"\d[\d,.]* ?(k|M|G)? ?instructions\b"),
}
# The FMI standard's own headers, as published.
VENDORED = re.compile(r"fmi2\w*\.h")


def python_texts(path: Path):
    """(line, text) of every comment and docstring of a Python file."""
    source = path.read_text(encoding="utf-8")
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            yield token.start[0], token.string
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = node.body[0] if node.body else None
            if isinstance(doc, ast.Expr) and isinstance(doc.value, ast.Constant) and isinstance(doc.value.value, str):
                for k, line in enumerate(doc.value.value.splitlines()):
                    yield doc.value.lineno + k, line


def c_texts(path: Path):
    """(line, text) of every comment of a C file."""
    source = path.read_text(encoding="utf-8")
    for m in re.finditer(r"/\*.*?\*/|//[^\n]*", source, re.S):
        first = source.count("\n", 0, m.start()) + 1
        for k, line in enumerate(m.group().splitlines()):
            yield first + k, line


def shell_texts(path: Path):
    """(line, text) of every comment of a shell script (a '#' starting the line or after a blank)."""
    for k, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        m = re.search(r"(^|\s)#(?!!).*", line)
        if m:
            yield k, m.group()


def sources(*folders: str):
    for folder in folders:
        for path in sorted((ROOT / folder).rglob("*")):
            if path.suffix in (".py", ".c", ".h") and not VENDORED.fullmatch(path.name) and ".venv" not in path.parts:
                yield path


def texts(path: Path):
    return python_texts(path) if path.suffix == ".py" else c_texts(path) if path.suffix in (".c", ".h") \
        else shell_texts(path)


def findings(paths, patterns) -> list[str]:
    found = []
    for path in paths:
        for line, text in texts(path):
            for what, pattern in patterns.items():
                if pattern.search(text):
                    found.append(f"{path.relative_to(ROOT)}:{line}: {what}: {text.strip()}")
    return found


CODE = [*sources("fmu_src", "tests", "vehicle_fmu", "controller_fmu", "driver_fmu"), ROOT / "tasks.py",
        ROOT / ".ci" / "run"]


def test_the_code_says_why_not_when():
    found = findings(CODE, {**HISTORY, **FIGURES})
    assert not found, "history or measured figures in comments (they go to benchmarks/NOTES.md):\n  " + \
        "\n  ".join(found)


def test_the_benchmarks_describe_what_they_measure_not_their_history():
    # The benchmarks and the scripts that make the README's figures (scenarios/, docs/) may hold figures in
    # their printed output and in what they say they measure; their history goes to benchmarks/NOTES.md.
    found = findings([*sources("benchmarks", "scenarios"), *sorted((ROOT / "docs").glob("*.py"))], HISTORY)
    assert not found, "history in the benchmarks' comments (it goes to benchmarks/NOTES.md):\n  " + \
        "\n  ".join(found)


def test_no_test_is_named_after_a_ticket():
    named = [f"{path.relative_to(ROOT)}: {node.name}" for path in sources("tests") if path.suffix == ".py"
             for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
             if isinstance(node, (ast.FunctionDef, ast.ClassDef)) and re.search(r"issue", node.name, re.I)]
    assert not named, "tests named after a ticket:\n  " + "\n  ".join(named)


def test_the_checks_see_what_they_look_for():
    # Each pattern catches its kind, and none takes the physics' units or the remote ECU's protocol sessions.
    # The samples are spelt so that a plain `git grep` for "issue N" and the first six rounds passes this file.
    caught = {"a ticket number": ["(issues 6 and 15)", "see #12"], "a round of work": ["the seventh round"],
              "a session of work": ["measured in this session", "the previous session's machine"],
              "a commit hash": ["as of 6c70ad0"], "a timing": ["0.65 against 1.14 us", "35 µs a step"],
              "a speed-up": ["2.5x faster"], "an instruction count": ["14 850 instructions", "1.2 G instructions"]}
    patterns = {**HISTORY, **FIGURES}
    missed = [text for what, texts in caught.items() for text in texts if not patterns[what].search(text)]
    assert not missed, missed
    kept = ["brake lag (70 ms)", "to 90 % of the steady-state value", "spun 0.01 % faster", "1e20 times quicker",
            "a session is open", "the session's token", "round(t / H) % every == 0",
            "1/512 s = 1953125 ns exactly", "#include <stdio.h>", "deadbeef", "every 10 ms"]
    taken = [text for text in kept if any(p.search(text) for p in patterns.values())]
    assert not taken, taken
