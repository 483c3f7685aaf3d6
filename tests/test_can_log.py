import itertools
import shutil
import subprocess
import sys
from pathlib import Path

import can
import pytest

from fmu_setm.can_bus import (
    DBC_PATH,
    CandumpLogger,
    FrameCodec,
    TxCounter,
    actuator_frame_id,
    make_message,
    open_bus,
    open_log,
    read_log,
    state_frame_id,
)

REPO_ROOT = Path(__file__).resolve().parents[1]
N_FRAMES = 300
STEP_S = 0.001
_channels = itertools.count()


def _frames(n=N_FRAMES):
    """Alternating actuator and state frames of four vehicles, 1 ms apart in sim time."""
    codec, tx = FrameCodec(), TxCounter()
    out = []
    for i in range(n):
        vehicle = 1 + (i // 2) % 4
        t_s = round(i * STEP_S, 6)
        if i % 2:
            fid = state_frame_id(vehicle)
            data = codec.encode_state(vehicle, 100.0 + i, 0.1, 20.0, 0.0, tx.next(fid))
        else:
            fid = actuator_frame_id(vehicle)
            data = codec.encode_actuator(vehicle, 10 * i, -i, tx.next(fid))
        out.append(make_message(fid, data, t_s))
    return out


@pytest.fixture(scope="module")
def bus_log(tmp_path_factory):
    """A candump log recorded from a virtual bus pair, and the frames that were sent."""
    path = tmp_path_factory.mktemp("log") / "bus.log"
    frames = _frames()
    channel = f"test-log-{next(_channels)}"
    with open_bus("virtual", channel) as tx_bus, open_bus("virtual", channel) as rx_bus:
        with CandumpLogger(path) as logger:
            for msg in frames:
                tx_bus.send(msg)
                received = rx_bus.recv(timeout=1.0)
                assert received is not None
                logger(received)
            assert rx_bus.recv(timeout=0.0) is None
    assert logger.frames_written == N_FRAMES
    assert logger.clamped == 0
    return path, frames


def test_log_reads_back_identically(bus_log):
    path, frames = bus_log
    got = list(can.LogReader(str(path)))
    assert len(got) == len(frames)
    for sent, back in zip(frames, got):
        assert back.arbitration_id == sent.arbitration_id
        assert not back.is_extended_id
        assert bytes(back.data) == bytes(sent.data)
        # The sender's simulation time survives the bus and the log (%f: 1 us).
        assert back.timestamp == pytest.approx(sent.timestamp, abs=5e-7)
        assert back.channel == "can0"


def test_read_log_helper(bus_log):
    path, frames = bus_log
    assert [m.arbitration_id for m in read_log(path)] == [m.arbitration_id for m in frames]


def test_log2long_reads_the_log(bus_log):
    if shutil.which("log2long") is None:
        pytest.skip("log2long (can-utils) is not on PATH")
    path, frames = bus_log
    with open(path, "rb") as log:
        out = subprocess.run(["log2long"], stdin=log, capture_output=True, check=True,
                             text=True).stdout
    lines = out.splitlines()
    assert len(lines) == len(frames)
    for line, msg in zip(lines, frames):
        fields = line.split()
        assert fields[1] == "can0"
        assert int(fields[2], 16) == msg.arbitration_id
        assert fields[3] == f"[{len(msg.data)}]"


def test_cantools_decode_reads_the_log(bus_log):
    path, frames = bus_log
    with open(path, "rb") as log:
        out = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC_PATH)],
            stdin=log, capture_output=True, check=True, text=True, cwd=REPO_ROOT).stdout
    assert "Unknown frame id" not in out
    lines = out.splitlines()
    assert len(lines) == len(frames)
    for line, msg in zip(lines, frames):
        vehicle = msg.arbitration_id & 0x7F
        kind = "VehicleState" if msg.arbitration_id >= 0x100 else "ActuatorCmd"
        assert f":: {kind}_{vehicle}(" in line


def test_candump_logger_clamps_backwards_time_and_counts(tmp_path):
    path = tmp_path / "back.log"
    times_s = [1.0, 2.0, 1.5, 3.0]
    msgs = [make_message(0x101, bytes(8), t) for t in times_s]
    with CandumpLogger(path, channel="vcan0") as logger:
        for msg in msgs:
            logger(msg)
    assert (logger.frames_written, logger.clamped) == (4, 1)
    assert [m.timestamp for m in can.LogReader(str(path))] == [1.0, 2.0, 2.0, 3.0]
    assert msgs[2].timestamp == 1.5  # the caller's message is left alone
    assert all(m.channel is None for m in msgs)


def test_candump_logger_rejects_bad_channel(tmp_path):
    with pytest.raises(ValueError):
        CandumpLogger(tmp_path / "x.log", channel="can 0")


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".csv"])
def test_open_log_by_suffix(tmp_path, suffix):
    path = tmp_path / f"bus{suffix}"
    frames = _frames(20)
    with open_log(path) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    back = list(read_log(path))
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == [
        (m.arbitration_id, bytes(m.data)) for m in frames]
