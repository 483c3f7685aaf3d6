"""Progress bars on stderr (tqdm), shown only when the stream is a terminal: tests,
pipes and files see nothing.

The library reports progress through a plain callable, progress(done, total); a
ProgressBar is one. It draws one bar per instance: the first call opens it, the call
with done >= total draws the 100 % line once and closes it, and every later call is
ignored (a run reports its last step twice: the stepper and the end of the run)."""

from __future__ import annotations

import shutil
import sys
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from tqdm import tqdm

WIDTH = 100   # the bar fits this many columns, like the tables


def _is_terminal(stream) -> bool:
    isatty = getattr(stream, "isatty", None)
    try:
        return bool(isatty and isatty())
    except (OSError, ValueError):   # a closed stream
        return False


class ProgressBar:
    def __init__(self, label: str, stream=None, unit: str = "step"):
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = _is_terminal(self.stream)
        self.label = label
        self.unit = unit
        self.finished = False
        self._bar: tqdm | None = None

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or self.finished:
            return
        total = max(int(total), 0)
        done = min(max(int(done), 0), total)
        if self._bar is None:
            from tqdm import tqdm
            # the size given, not tqdm's own look-up: a terminal that reports 0 rows (a
            # bare pty) would hide the bar
            size = shutil.get_terminal_size((WIDTH, 24))
            self._bar = tqdm(total=total, desc=self.label, unit=self.unit, file=self.stream, leave=True,
                             ncols=min(size.columns, WIDTH), nrows=size.lines)
        elif self._bar.total != total:
            self._bar.total = total
        if done >= total:
            # close() draws the final state: the 100 % line, once, then a newline
            self._bar.n = total
            self._bar.close()
            self.finished = True
        elif done > self._bar.n:
            self._bar.update(done - self._bar.n)
