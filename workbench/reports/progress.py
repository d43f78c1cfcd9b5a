"""A small progress bar on stderr (a carriage-return bar on a terminal, lines otherwise)."""

from __future__ import annotations

import sys
import time
from typing import TextIO

BAR_WIDTH = 30


class ProgressBar:
    def __init__(self, label: str, stream: TextIO | None = None) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def __call__(self, done: int, total: int, note: str = "") -> None:
        frac = done / total if total else 1.0
        bar = "#" * int(BAR_WIDTH * frac) + "-" * (BAR_WIDTH - int(BAR_WIDTH * frac))
        elapsed = time.perf_counter() - self.start
        eta = elapsed / frac - elapsed if frac > 0 else float("nan")
        text = f"{self.label} [{bar}] {done}/{total} {elapsed:.1f}s eta {eta:.1f}s {note}".rstrip()
        if self.tty:
            self.stream.write("\r" + text + ("\n" if done >= total else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
