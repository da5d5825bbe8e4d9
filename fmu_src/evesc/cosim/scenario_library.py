"""The scenario library: the TOML files of the repository's scenarios/ folder, by name (the file's stem), so
that `evesc run sine_with_dwell` needs no path. In a checkout it is the checkout's folder, in an installed
package the copy its wheel carries (fmi.build.source_root)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

from ..fmi.build import source_root

FOLDER = "scenarios"
SUMMARY_CHARS = 100   # a description's first sentence is cut to this for the listing


def folder() -> Path | None:
    """The library's folder, or None where there is none."""
    root = source_root()
    return root / FOLDER if root is not None and (root / FOLDER).is_dir() else None


def names() -> list[str]:
    """The library's scenario names, sorted."""
    where = folder()
    return sorted(path.stem for path in where.glob("*.toml")) if where is not None else []


def find(name: str | Path) -> Path | None:
    """The library file `name` stands for ("sine_with_dwell" or "sine_with_dwell.toml"), or None. A name with a
    folder in it is a path, never a library name."""
    text = str(name)
    stem = text.removesuffix(".toml")
    if not stem or Path(text).name != text or stem not in names():
        return None
    return folder() / f"{stem}.toml"


def summary(path: Path) -> str:
    """The first sentence of the file's description, on one line, or "" without one (or unreadable)."""
    try:
        description = tomllib.loads(path.read_text(encoding="utf-8-sig")).get("description", "")
    except (OSError, ValueError):
        return ""
    if not isinstance(description, str):
        return ""
    text = " ".join(description.split())
    sentence = re.split(r"\.\s+(?=[A-Z])", text, maxsplit=1)[0].rstrip(".")   # not at "Figs. 11"
    return sentence if len(sentence) <= SUMMARY_CHARS else sentence[:SUMMARY_CHARS - 3].rstrip() + "..."


def listing() -> list[tuple[str, str]]:
    """(name, one-line description) of every library scenario."""
    where = folder()
    return [(name, summary(where / f"{name}.toml")) for name in names()] if where is not None else []
