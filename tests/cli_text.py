"""What the CLI prints, read back: a message of `fmu-setm: ...` is wrapped at 100 columns,
the lines after its first indented (fmu_setm.cli.message_text); the tests compare the
message with the wrapping undone."""

from __future__ import annotations

WIDTH = 100


def messages(text: str) -> list[str]:
    """The lines of text with each message's continuation lines (indented, after a line
    that starts `fmu-setm`) joined back to it by one space."""
    out: list[str] = []
    for line in text.strip().splitlines():
        if out and line.startswith("  ") and out[-1].startswith("fmu-setm"):
            out[-1] += " " + line.strip()
        else:
            out.append(line)
    return out


def joined(text: str) -> list[str]:
    """The lines of text with every indented line joined to the line before it by one
    space: a note or a listing's entry as the one line it was before wrapping."""
    out: list[str] = []
    for line in text.splitlines():
        if out and out[-1] and line.startswith("  "):
            out[-1] += " " + line.strip()
        else:
            out.append(line)
    return out


def assert_fits(*texts: str) -> None:
    """Every line of texts within 100 columns; a longer one only as a word alone (a path
    longer than that is printed whole, so it can be copied)."""
    wide = [line for text in texts for line in text.splitlines()
            if len(line) > WIDTH and " " in line.strip()]
    assert not wide, "\n".join(f"{len(line)}: {line}" for line in wide)


def one_message(err: str) -> str:
    """stderr holding exactly one message and no traceback, each of its lines within 100
    columns (assert_fits): the message unwrapped."""
    assert "Traceback" not in err, err
    found = messages(err)
    assert len(found) == 1, err
    assert_fits(err)
    return found[0]
