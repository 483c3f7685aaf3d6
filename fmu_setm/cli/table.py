"""Plain-text tables for the terminal: every table and note of a report fits WIDTH
columns (split a table that does not; the JSON files keep every number)."""

from __future__ import annotations

import textwrap

WIDTH = 100


def fmt(v, digits=3):
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v != v or v in (float("inf"), float("-inf")):
            return "never" if v == float("inf") else "-"
        return f"{v:.{digits}f}"
    return str(v)


def render(headers: list[str], rows: list[list]) -> str:
    cells = [[fmt(c) for c in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h) for i, h in enumerate(headers)]
    line = lambda r: "  ".join(c.rjust(w) for c, w in zip(r, widths))
    sep = "  ".join("-" * w for w in widths)
    return "\n".join([line(headers), sep] + [line(r) for r in cells])


def wrap(text: str, width: int = WIDTH) -> str:
    """A note as lines of at most width columns, the lines after the first indented."""
    return textwrap.fill(text, width, subsequent_indent="  ", break_on_hyphens=False, break_long_words=False)


def widest(text: str) -> int:
    """The widest line of text, in columns."""
    return max((len(line) for line in text.splitlines()), default=0)
