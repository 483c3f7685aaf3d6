"""Bus load of a synthetic log against numbers computed by hand, and the CLI."""

import json
import subprocess
import sys

import can
import pytest

from fmu_setm.can_bus.busload import Frame, busload
from fmu_setm.cli import main as cli_main

from cli_text import one_message

BITRATE_BPS = 500_000

# Frame lengths from tests/test_can_timing.py (derived there by hand):
#   000#0000000000000000  127 bits = 254 us      7FF#FFFFFFFFFFFFFFFF  126 bits = 252 us
#   000# (no data)         53 bits = 106 us      1FFFFFFF# (29-bit)     74 bits = 148 us
#   000#R8 (remote, DLC 8) 52 bits = 104 us
LOG = """\
(0.000000) can0 000#0000000000000000
(0.000500) can0 7FF#FFFFFFFFFFFFFFFF
(0.012000) can0 000#
(0.500000) can0 20000080#0000000000000000
(1.250000) can0 1FFFFFFF#
(1.255000) can0 000#R8
"""


@pytest.fixture
def log(tmp_path):
    path = tmp_path / "bus.log"
    path.write_text(LOG)
    return path


def test_synthetic_log_by_hand(log):
    r = busload(log, BITRATE_BPS)
    assert r["frames"] == 5
    assert r["error_frames_skipped"] == 1          # the 20000080# line is an error frame
    assert r["total_bits"] == 127 + 126 + 53 + 74 + 52 == 432
    assert r["busy_s"] == pytest.approx(432 / BITRATE_BPS)                 # 864 us
    # first timestamp 0 .. end of the last frame: 1.255 s + 104 us
    assert r["duration_s"] == pytest.approx(1.255104)
    assert r["load_pct_mean"] == pytest.approx(100 * 864e-6 / 1.255104)   # 0.0688 %
    # 10 ms windows from 0: [0, 10 ms) holds 127 + 126 bits = 506 us -> 5.06 %;
    # [10, 20 ms) 53 bits -> 1.06 %; [1.25, 1.26 s) 74 + 52 bits -> 2.52 %.
    assert r["load_pct_peak_10ms"] == pytest.approx(5.06)
    assert r["load_pct_peak_10ms_start_s"] == pytest.approx(0.0)
    # 1 s windows: [0, 1 s) 127 + 126 + 53 = 306 bits = 612 us -> 0.0612 %;
    # [1, 2 s) 126 bits = 252 us -> 0.0252 %.
    assert r["load_pct_per_1s"] == pytest.approx([0.0612, 0.0252])
    assert r["load_pct_peak_1s"] == pytest.approx(0.0612)
    assert r["by_id"]["000"]["frames"] == 3
    assert r["by_id"]["000"]["bits"] == 127 + 53 + 52
    assert r["by_id"]["7FF"] == {"frames": 1, "bits": 126, "load_pct_mean": pytest.approx(100 * 252e-6 / 1.255104)}
    assert r["by_id"]["1FFFFFFF"]["bits"] == 74


def test_worst_case_stuffing(log):
    r = busload(log, BITRATE_BPS, exact=False)
    # 135 + 135 (8 bytes), 55 (0 bytes), 80 (0 bytes, 29-bit), 55 (remote: no data field)
    assert r["total_bits"] == 135 + 135 + 55 + 80 + 55
    assert r["stuffing"] == "worst-case"


def test_windows_align_to_the_first_frame():
    # First frame at 100.003 s: the 10 ms windows are [100.003, 100.013), [100.013, ...),
    # so the frames at 100.003 and 100.0125 share one (a grid on whole 10 ms would split
    # them) and the one at exactly 100.013 opens the next.
    frames = [(100.003, 0x000, bytes(8), False), (100.0125, 0x7FF, b"\xff" * 8, False),
              (100.013, 0x000, b"", False)]
    r = busload(frames, BITRATE_BPS)
    assert r["load_pct_peak_10ms"] == pytest.approx(100 * (127 + 126) / BITRATE_BPS / 0.010)
    assert r["load_pct_peak_10ms_start_s"] == pytest.approx(100.003)
    assert r["t_first_s"] == pytest.approx(100.003)


def test_overload_is_shown_not_clamped():
    # Two 127-bit frames stamped at the same instant, as a simulation may send them: the
    # span is one frame's 254 us, the bus time two frames' 508 us.
    r = busload([(0.0, 0x000, bytes(8), False), (0.0, 0x000, bytes(8), False)], BITRATE_BPS)
    assert r["duration_s"] == pytest.approx(254e-6)
    assert r["load_pct_mean"] == pytest.approx(200.0)


def test_single_frame_and_messages_and_empty():
    r = busload([can.Message(timestamp=2.0, arbitration_id=0x000, data=bytes(8), is_extended_id=False)],
                BITRATE_BPS)
    assert (r["frames"], r["total_bits"]) == (1, 127)
    assert r["load_pct_mean"] == pytest.approx(100.0)
    r = busload([], BITRATE_BPS)
    assert (r["frames"], r["total_bits"], r["load_pct_peak_1s"]) == (0, 0, 0.0)


def test_fd_frames_need_the_data_bitrate():
    frames = [Frame(0.0, 0x000, b"", fd=True, brs=True)]
    with pytest.raises(ValueError, match="data-phase bit rate"):
        busload(frames, BITRATE_BPS)
    # 32 arbitration-rate bits + 32 data-rate bits (tests/test_can_timing.py)
    r = busload(frames, BITRATE_BPS, fd_bitrate_bps=2_000_000)
    assert r["total_bits"] == 64
    assert r["busy_s"] == pytest.approx(80e-6)


def test_bad_bitrate_raises():
    with pytest.raises(ValueError):
        busload([], 0)


# --- the CLI ---------------------------------------------------------------------------

def _cli(*args):
    return subprocess.run([sys.executable, "-m", "fmu_setm", "busload", *map(str, args)],
                          capture_output=True, text=True, timeout=60)


def test_cli_json(log):
    proc = _cli(log, "--bitrate", BITRATE_BPS, "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    for key in ("frames", "total_bits", "duration_s", "load_pct_mean", "load_pct_peak_10ms",
                "load_pct_peak_1s", "by_id"):
        assert key in out
    assert out["frames"] == 5
    assert out["total_bits"] == 432
    assert out["load_pct_peak_10ms"] == pytest.approx(5.06)
    assert out["by_id"]["7FF"]["frames"] == 1


def _one_line_error(proc):
    assert proc.returncode == 2
    return one_message(proc.stderr)   # its wrapping at 100 columns undone


def test_cli_missing_file(tmp_path):
    line = _one_line_error(_cli(tmp_path / "nope.log", "--bitrate", BITRATE_BPS))
    assert "nope.log" in line and "no such file" in line


def test_cli_zero_bitrate(log):
    line = _one_line_error(_cli(log, "--bitrate", 0))
    assert "--bitrate" in line and "> 0" in line


def test_cli_errors_in_process(tmp_path, log, capsys):
    bad = tmp_path / "bad.log"
    bad.write_text("this is not a candump line\n")
    assert cli_main(["busload", str(bad), "--bitrate", "500000"]) == 2
    assert "not a readable CAN log" in one_message(capsys.readouterr().err)
    assert cli_main(["busload", str(tmp_path / "bus.xyz"), "--bitrate", "500000"]) == 2
    assert cli_main(["busload", str(log), "--bitrate", "-5"]) == 2
    assert cli_main(["busload", str(log), "--bitrate", "fast"]) == 2
    assert cli_main(["busload", str(log), "--bitrate", "500000", "--fd-bitrate", "0"]) == 2
    capsys.readouterr()


def test_cli_text_report(log, capsys):
    assert cli_main(["busload", str(log), "--bitrate", "500000"]) == 0
    out = capsys.readouterr().out
    assert "5 frames" in out and "total bits 432" in out
    assert "peak 10 ms 5.06 %" in out
    assert "1FFFFFFF" in out


# ---- offered and carried (issue 24, item 5) -------------------------------------------------------

def test_carried_load_never_exceeds_100_percent_where_the_offered_one_does():
    """A burst of 40 8-byte frames stamped at one instant (10.3 ms of bus time at 500
    kbit/s) and a frame straddling a 10 ms edge: the offered load (whole frames per
    window, canbusload's way) is above 100 %, the carried one (the wire after the frame
    before, split at the edges) is exactly 100 % where the wire is busy, never above."""
    from fmu_setm.can_bus.timing import frame_bits
    bit_s = 1 / 500_000
    d = frame_bits(0x100, 8) * bit_s
    burst = [Frame(1.0, 0x100, bytes(8)) for _ in range(40)]
    res = busload(burst, 500_000)
    assert res["load_pct_peak_10ms"] == pytest.approx(100 * 40 * d / 0.010)
    assert res["load_pct_peak_10ms"] > 100 and res["carried_pct_peak_10ms"] == pytest.approx(100.0)
    assert res["carried_pct_peak_10ms"] <= 100.0
    # back to back frames whose 10 ms windows each take a frame cut by their edge
    frames = [Frame(1.0 + k * d, 0x100, bytes(8)) for k in range(200)]
    res = busload(frames, 500_000)
    assert res["load_pct_peak_10ms"] > 100.0 >= res["carried_pct_peak_10ms"] > 99.9
    # a quiet bus: both the same
    calm = busload([Frame(1.0 + 0.1 * k, 0x100, bytes(8)) for k in range(20)], 500_000)
    assert calm["carried_pct_peak_10ms"] == pytest.approx(calm["load_pct_peak_10ms"])
    assert calm["carried_pct_peak_1s"] == pytest.approx(calm["load_pct_peak_1s"])


def test_the_text_report_gives_window_times_from_the_first_frame_and_says_which_load(tmp_path, capsys):
    import re
    # the fixture's frames, stamped as a run's bus.log is: 1e9 s plus simulation time
    log = tmp_path / "epoch.log"
    log.write_text(re.sub(r"\((\d+\.\d+)\)", lambda m: f"({1e9 + float(m.group(1)):.6f})", LOG))
    assert cli_main(["busload", str(log), "--bitrate", "500000"]) == 0
    out = capsys.readouterr().out
    assert "offered load" in out and "carried load" in out and "at most 100 %" in out
    assert "times below from the first frame" in out
    # no window start with the log's epoch still on (the fixture's frames are at 1e9 + t)
    rows = [line.split() for line in out.splitlines() if line.strip() and line.split()[0].replace(".", "").isdigit()]
    assert rows and all(float(r[0]) < 1000 for r in rows), rows
