"""Rows of floats as CSV text, the one way evesc writes timeseries.csv, and the process that does it on another
core (cosim.observers.CsvStream).

Each value is Python's shortest repr that reads back to the same float; a row list's repr joins them in C.
Standard library only, so that the process starts fast:

    python -P -m evesc.support.csv_rows WIDTH   # raw doubles on stdin, WIDTH to a row; CSV text on stdout
"""

from __future__ import annotations

import os
import signal
import sys
from array import array


def format_rows(values: list[float], width: int) -> str:
    """`values` (row after row, `width` to a row) as CSV lines."""
    return "".join(repr(values[i:i + width])[1:-1].replace(" ", "") + "\n" for i in range(0, len(values), width))


def main(argv: list[str]) -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # a terminal's Ctrl-C reaches it too: its parent decides
    width = int(argv[0])
    size = 8 * width
    out = os.fdopen(1, "w", newline="", encoding="utf-8", buffering=1 << 20)
    read, rest = sys.stdin.buffer.read1, b""
    while True:
        chunk = read(1 << 20)
        if not chunk:
            break
        data = rest + chunk
        whole = len(data) // size * size
        values, rest = array("d", data[:whole]).tolist(), data[whole:]
        out.write(format_rows(values, width))
    out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
