"""The README's few lines for fmpy's SSP master and for libcosim run as written (on a
fresh export, for 0.5 s instead of 10 s)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def snippet(after: str) -> str:
    """The first indented code block after the paragraph that starts with `after`."""
    text = README.read_text(encoding="utf-8")
    start = text.index(after)
    block = re.search(r"\n\n((?:    .*\n|\n)+)", text[start:])
    return "\n".join(line[4:] for line in block.group(1).splitlines())


@pytest.mark.parametrize("after, shorten", [
    ("fmpy's SSP master (", ("stop_time=10.0", "stop_time=0.5")),
    ("OSP libcosim (", ("ex.step(10_000)", "ex.step(500)")),
])
def test_readme_snippet_runs(exported, tmp_path, after, shorten):
    code = snippet(after)
    assert shorten[0] in code
    code = (code.replace(shorten[0], shorten[1]).replace('"export/', f'"{exported.out_dir}/')
            .replace('os.chdir("export")', f'os.chdir("{exported.out_dir}")'))
    (exported.out_dir / "bus.log").unlink(missing_ok=True)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    printed = proc.stdout.strip().splitlines()[-1]
    # the ECU fired at least at the start (updates > 0)
    numbers = [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?", printed)]
    assert numbers and numbers[0] > 0, printed
    # the log goes where the snippet says, nothing into the working directory
    assert (exported.out_dir / "bus.log").is_file()
    assert not (tmp_path / "bus.log").exists()
