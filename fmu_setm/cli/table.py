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


def wrap(text: str, width: int = WIDTH, indent: str = "") -> str:
    """A note as lines of at most width columns (a word longer than that stays whole), the
    first indented by `indent`, those after it by two more spaces."""
    return textwrap.fill(text, width, initial_indent=indent, subsequent_indent=indent + "  ",
                         break_on_hyphens=False, break_long_words=False)


def headed(head: str, text: str, sep: str = " ", width: int = WIDTH) -> str:
    """A head (a path, whole so it can be copied) and its text: one line when it fits width
    columns, else the head alone and the text wrapped below it, indented."""
    line = f"{head}{sep}{text}"
    return line if len(line) <= width else f"{head}\n" + wrap(text, width, indent="  ")


def path_note(path, note: str, width: int = WIDTH) -> str:
    """A path and its note in parentheses, as headed()."""
    return headed(str(path), f"({note})", "  ", width)


def clip(text: str, width: int = WIDTH) -> str:
    """One line cut to width columns from the left, "..." for what is cut (a function's
    file path, whose end says the most)."""
    return text if len(text) <= width else "..." + text[len(text) - width + 3:]


def widest(text: str) -> int:
    """The widest line of text, in columns."""
    return max((len(line) for line in text.splitlines()), default=0)


ALARMS_SHOWN = 10


def alarm_lines(alarms: list[dict], limit: int = ALARMS_SHOWN, width: int = WIDTH) -> list[str]:
    """summary.json's security.alarms as lines of at most width columns: a title, one
    line per alarm (time, kind, id, vehicle, who saw it), at most `limit` of them, then
    "... and N more"."""
    if not alarms:
        return ["security alarms: none"]
    lines = [f"security alarms: {len(alarms)}"]
    for a in alarms[:limit]:
        vehicle = f"vehicle {a['vehicle']}" if a.get("vehicle") is not None else "no vehicle"
        line = (f"  t = {fmt(float(a['t_s']), 6):>12} s  {str(a['kind']):<12}  {str(a['id']):<10}  "
                f"{vehicle:<11}  seen by {a['node']}")
        lines.append(line if len(line) <= width else line[:width - 3] + "...")
    if len(alarms) > limit:
        lines.append(f"  ... and {len(alarms) - limit} more (summary.json: security.alarms)")
    return lines


def print_alarms(alarms: list[dict], file=None, limit: int = ALARMS_SHOWN) -> None:
    """Print alarm_lines (to stdout unless file is given)."""
    print("\n".join(alarm_lines(alarms, limit)), file=file)
