"""Output files that cannot be overwritten by mistake or mixed.

Every file evesc writes goes through `replacing`: a temporary file made with O_EXCL beside the target under
an unpredictable name, renamed onto the target, which must be a regular file or absent (never a directory, a
device, a FIFO or a symlink). An output directory is locked for the command that writes into it.
Standard library only: the command line imports this before numpy.
"""

from __future__ import annotations

import os
import stat
import tempfile
from contextlib import contextmanager
from pathlib import Path


class OutputError(ValueError):
    """An output path that must not or cannot be written (exit 2, one message naming it)."""


class PartialOutput(OutputError):
    """A run that finished and wrote its summary.json, but not every output: `missing` maps each file left
    out to what happened (a helper process that died, say); `summary` is what summary.json holds. Exit 2,
    one line naming the missing files, after the run's summary."""

    def __init__(self, out: Path, missing: dict[str, str], summary: dict):
        self.out, self.missing, self.summary = Path(out), dict(missing), summary
        reasons: dict[str, list[str]] = {}
        for name, why in self.missing.items():
            reasons.setdefault(why, []).append(name)
        text = "; ".join(f"{', '.join(names)}: {why}" for why, names in reasons.items())
        super().__init__(f"{text}; summary.json and the other results are in {self.out}")


def check_target(path: Path) -> None:
    """Refuse an output target that exists and is not a regular file (a directory, a device, a FIFO, a
    socket or a symlink: nothing is ever written through or over one)."""
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    if not stat.S_ISREG(mode):
        kind = next((name for test, name in _KINDS if test(mode)), "not a regular file")
        raise OutputError(f"{path}: is a {kind}, not a regular file: refusing to replace it")


_KINDS = ((stat.S_ISDIR, "directory"), (stat.S_ISLNK, "symbolic link"), (stat.S_ISCHR, "character device"),
          (stat.S_ISBLK, "block device"), (stat.S_ISFIFO, "FIFO"), (stat.S_ISSOCK, "socket"))


def _open(fd: int, binary: bool):
    return os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", newline="", encoding="utf-8")


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode a plain open() gives a new file: 0666 less the umask."""
    return 0o666 & ~_umask()


@contextmanager
def replacing(path: str | Path, binary: bool = False):
    """A file object on a new temporary file beside `path`, renamed onto it when the block ends.

    The temporary file is made by tempfile.mkstemp in the target's directory (O_CREAT | O_EXCL, an
    unpredictable name: never an existing file or a symlink), gets the mode a plain open() would give
    (0666 less the umask), and is removed on every failure; `path` must be a regular file or absent, checked
    before and again just before the rename. An OSError (a full disk, say) becomes an OutputError naming
    `path`."""
    path = Path(path)
    check_target(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent or ".")
    except OSError as exc:
        raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
    try:
        os.fchmod(fd, file_mode())
        with _open(fd, binary) as handle:
            yield handle
        check_target(path)
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError):
            raise OutputError(f"{path}: cannot write ({exc.strerror or exc})") from None
        raise


LOCK_NAME = ".evesc.lock"
_HELD_LOCKS: dict[str, int] = {}


def lock_output_dir(out: str | Path) -> Path:
    """Create `out` if need be and hold an exclusive lock on it for the rest of this process (fcntl.flock on
    out/.evesc.lock, opened without following a symlink): a second evesc command writing there at the same
    time is refused with an OutputError instead of mixing its files with this one's."""
    import fcntl
    if not str(out).strip():
        raise OutputError("--out: an empty path (give a directory)")
    out = Path(out)
    key = os.path.realpath(out)
    if key in _HELD_LOCKS:
        return out
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd = os.open(out / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
    except OSError as exc:
        raise OutputError(f"{out}: not writable ({exc.strerror or exc})") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OutputError(f"{out / LOCK_NAME}: not a regular file")
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise OutputError(f"{out}: another evesc command is writing there now; wait for it to finish or "
                          f"choose another --out") from None
    except BaseException:
        os.close(fd)
        raise
    _HELD_LOCKS[key] = fd
    _check_report(out)
    return out


# The first line of every report.md evesc writes (an HTML comment: invisible in rendered Markdown).
REPORT_MARKER = "<!-- report.md written by evesc; the next evesc command into this folder rewrites it -->"
# A folder holding one of these is an evesc output folder (its report.md may predate the marker).
RESULT_FILES = ("summary.json", "timeseries.csv", "esc_comparison.json", "fmvss126.json", "compare.json",
                "demo.json", "runs.csv")


def _check_report(out: Path) -> None:
    """Refuse an output folder whose report.md evesc did not write (it would be overwritten)."""
    path = out / "report.md"
    check_target(path)
    if not path.exists() or any((out / name).exists() for name in RESULT_FILES):
        return
    with open(path, encoding="utf-8", errors="replace") as handle:
        first = handle.readline(len(REPORT_MARKER) + 2).rstrip("\n")
    if first != REPORT_MARKER:
        raise OutputError(f"{path}: not a report evesc wrote; refusing to overwrite it (choose another --out)")


def save_png(fig, path: str | Path, dpi: int = 110) -> Path:
    """A matplotlib figure written as PNG through `replacing`."""
    path = Path(path)
    with replacing(path, binary=True) as handle:
        fig.savefig(handle, dpi=dpi, format="png")
    return path
