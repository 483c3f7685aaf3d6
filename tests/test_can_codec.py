import math
import random
import subprocess
import sys
from pathlib import Path

import cantools
import pytest

from fmu_setm.can_bus import (
    DBC_PATH,
    POSX_RANGE_M,
    E2EReceiver,
    FrameCodec,
    TxCounter,
    actuator_frame_id,
    build_database,
    state_frame_id,
    unwrap_x,
)
from fmu_setm.can_bus.dbc import DBC_VEHICLES, dbc_text

REPO_ROOT = Path(__file__).resolve().parents[1]
MAX_VEHICLES = DBC_VEHICLES

# signal: (scale, minimum, maximum)
ACTUATOR_SIGNALS = {"force_x_n": (1, -32768, 32767), "force_y_n": (1, -32768, 32767)}
STATE_SIGNALS = {
    "x_wrapped_m": (0.002, 0.0, 2097.150),
    "y_m": (0.01, -10.0, 30.95),
    "vx_mps": (0.02, -5.0, 35.94),
    "vy_mps": (0.01, -2.56, 2.55),
}
EPS = 1e-9


@pytest.fixture(scope="module")
def codec():
    return FrameCodec()


# --- DBC ---------------------------------------------------------------------------------

def test_committed_dbc_equals_generator():
    assert DBC_PATH.read_bytes() == dbc_text().encode("utf-8"), (
        "can_bus/fmu_setm.dbc is stale: run python -m can_bus.dbc")


def test_dbc_main_writes_the_committed_file(tmp_path):
    out = tmp_path / "out.dbc"
    subprocess.run([sys.executable, "-m", "fmu_setm.can_bus.dbc", "-o", str(out)], cwd=REPO_ROOT,
                   check=True, capture_output=True)
    assert out.read_bytes() == DBC_PATH.read_bytes()


@pytest.mark.parametrize("which", ["plain", "secoc"])
def test_the_codecs_database_encodes_and_decodes_every_frame_as_the_committed_file_does(which):
    """The codec builds its database from the definitions instead of parsing the file
    (start-up time): every message, every signal, random raw values in range, the same
    bytes from both, and both decode them to the same values."""
    from fmu_setm.can_bus.codec import load_database, load_secoc_database
    from fmu_setm.can_bus.dbc import SECOC_DBC_PATH
    built = load_database() if which == "plain" else load_secoc_database()
    parsed = cantools.database.load_file(str(DBC_PATH if which == "plain" else SECOC_DBC_PATH))
    assert [m.name for m in built.messages] == [m.name for m in parsed.messages]
    rng = random.Random(7)
    for mb, mp in zip(built.messages, parsed.messages):
        assert (mb.frame_id, mb.length, mb.is_extended_frame, mb.is_fd, mb.senders) == \
               (mp.frame_id, mp.length, mp.is_extended_frame, mp.is_fd, mp.senders), mb.name
        assert [(s.name, s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset, s.minimum, s.maximum)
                for s in mb.signals] == \
               [(s.name, s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset, s.minimum, s.maximum)
                for s in mp.signals], mb.name
        for _ in range(5):
            raw = {}
            for sig in mb.signals:
                lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
                hi = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
                if sig.minimum is not None:
                    lo = max(lo, math.ceil((sig.minimum - sig.offset) / sig.scale - 1e-9))
                if sig.maximum is not None:
                    hi = min(hi, math.floor((sig.maximum - sig.offset) / sig.scale + 1e-9))
                raw[sig.name] = rng.randint(lo, hi)
            data = mb.encode(raw, scaling=False)
            assert data == mp.encode(raw, scaling=False), mb.name
            assert mb.decode(data) == mp.decode(data), mb.name


def test_dbc_loads_and_is_consistent():
    db = cantools.database.load_file(str(DBC_PATH))
    # per vehicle a command, a state broadcast, the rig's two sensor frames and its ECU's
    # alarm frame; the rig's clock and alarm frame
    assert len(db.messages) == 5 * MAX_VEHICLES + 2
    ids = [m.frame_id for m in db.messages]
    assert len(set(ids)) == len(ids)
    assert {n.name for n in db.nodes} == {"GW", "RIG"} | {f"ECU_{n}" for n in range(1, MAX_VEHICLES + 1)}
    for m in db.messages:
        assert not m.is_extended_frame and not m.is_fd
        assert m.frame_id <= 0x7FF
        assert m.length <= 8
        assert m.comment
        used = set()
        for s in m.signals:
            assert s.byte_order == "little_endian"
            assert s.comment
            bits = set(range(s.start, s.start + s.length))
            assert not bits & used, f"{m.name}.{s.name} overlaps"
            assert max(bits) < 8 * m.length
            used |= bits


def test_message_layouts():
    db = build_database(4)
    act = db.get_message_by_name("ActuatorCmd_3")
    assert (act.frame_id, act.length, act.senders) == (0x083, 6, ["ECU_3"])
    layout = {s.name: (s.start, s.length, s.is_signed) for s in act.signals}
    assert layout == {"ForceX": (0, 16, True), "ForceY": (16, 16, True),
                      "Counter": (32, 4, False), "CRC": (40, 8, False)}
    assert act.get_signal_by_name("ForceX").receivers == ["GW"]

    st = db.get_message_by_name("VehicleState_3")
    assert (st.frame_id, st.length, st.senders) == (0x103, 8, ["ECU_3"])
    layout = {s.name: (s.start, s.length, s.scale, s.offset) for s in st.signals}
    assert layout == {"PosX": (0, 20, 0.002, 0), "PosY": (20, 12, 0.01, -10),
                      "VelX": (32, 11, 0.02, -5), "VelY": (43, 9, 0.01, -2.56),
                      "Counter": (52, 4, 1, 0), "CRC": (56, 8, 1, 0)}
    assert sum(s.length for s in st.signals) == 64
    assert sorted(st.get_signal_by_name("PosX").receivers) == ["ECU_1", "ECU_2", "ECU_4"]

    alarm = db.get_message_by_name("IdsAlarm_3")
    assert (alarm.frame_id, alarm.length, alarm.senders) == (0x004, 8, ["ECU_3"])
    layout = {s.name: (s.start, s.length) for s in alarm.signals}
    assert layout == {"Kind": (0, 3), "Cleared": (3, 1), "Extended": (4, 1), "AlarmId": (8, 29),
                      "Counter": (40, 4), "CRC": (56, 8)}
    assert sorted(alarm.get_signal_by_name("Kind").receivers) == ["ECU_1", "ECU_2", "ECU_4", "GW", "RIG"]
    rig = db.get_message_by_name("RigAlarm")
    assert (rig.frame_id, rig.senders) == (0x001, ["RIG"])
    # an alarm wins arbitration over every frame it can be about
    others = [m.frame_id for m in db.messages if not m.name.endswith("Alarm") and "Alarm_" not in m.name]
    assert max(m.frame_id for m in db.messages if "Alarm" in m.name) < min(others)


def test_alarm_frames_round_trip_and_cantools_reads_them(codec):
    from fmu_setm.can_bus.dbc import ALARM_KIND_CODES
    db = cantools.database.load_file(str(DBC_PATH))
    for vehicle, code, fid, ext, cleared in ((2, 0, 0x082, False, False), (0, 1, 0x000, False, True),
                                             (MAX_VEHICLES, 3, 0x18DAF110, True, False)):
        data = codec.encode_alarm(vehicle, code, fid, ext, cleared, 17)
        frame_id = 0x001 + vehicle
        dec = codec.decode(frame_id, data)
        assert dec.kind == "alarm" and dec.vehicle == vehicle and dec.crc_ok and dec.counter == 1
        assert dec.values == {"kind_code": code, "cleared": cleared, "extended": ext, "alarm_id": fid}
        # the committed DBC, read by cantools alone, says the same
        sig = db.get_message_by_frame_id(frame_id).decode(data)
        assert (sig["Kind"], sig["AlarmId"], sig["Cleared"], sig["Extended"]) == (code, fid, cleared, ext)
        assert ALARM_KIND_CODES[code] in ("spoofing", "flooding", "replay", "auth_failure")
    with pytest.raises(ValueError):
        codec.encode_alarm(1, 4, 0x082, False, False, 0)          # no such kind
    with pytest.raises(ValueError):
        codec.encode_alarm(1, 0, 0x800, False, False, 0)          # not an 11-bit id


def test_build_database_bounds():
    with pytest.raises(ValueError):
        build_database(0)
    with pytest.raises(ValueError):
        build_database(128)
    assert len(build_database(127).messages) == 5 * 127 + 2


# --- encode / decode -------------------------------------------------------------------

def _random_in_range(rng, signals):
    return {k: rng.uniform(lo, hi) for k, (_, lo, hi) in signals.items()}


def test_round_trip_within_half_step(codec):
    rng = random.Random(7)
    for i in range(1000):
        n = rng.randrange(1, MAX_VEHICLES + 1)
        counter = i % 16
        a = _random_in_range(rng, ACTUATOR_SIGNALS)
        d = codec.decode(actuator_frame_id(n),
                         codec.encode_actuator(n, a["force_x_n"], a["force_y_n"], counter))
        assert (d.kind, d.vehicle, d.counter, d.crc_ok) == ("actuator", n, counter, True)
        for key, (scale, _, _) in ACTUATOR_SIGNALS.items():
            assert abs(d.values[key] - a[key]) <= scale / 2 + EPS, key

        s = _random_in_range(rng, STATE_SIGNALS)
        d = codec.decode(state_frame_id(n), codec.encode_state(
            n, s["x_wrapped_m"], s["y_m"], s["vx_mps"], s["vy_mps"], counter))
        assert (d.kind, d.vehicle, d.counter, d.crc_ok) == ("state", n, counter, True)
        for key, (scale, _, _) in STATE_SIGNALS.items():
            assert abs(d.values[key] - s[key]) <= scale / 2 + EPS, key


def test_frame_lengths(codec):
    assert len(codec.encode_actuator(1, 0, 0, 0)) == 6
    assert len(codec.encode_state(1, 0, 0, 0, 0, 0)) == 8


def test_out_of_range_values_are_clamped(codec):
    d = codec.decode(0x081, codec.encode_actuator(1, 1e9, -1e9, 0))
    assert d.values == {"force_x_n": 32767, "force_y_n": -32768}
    d = codec.decode(0x081, codec.encode_actuator(1, math.inf, -math.inf, 0))
    assert d.values == {"force_x_n": 32767, "force_y_n": -32768}
    hi = codec.decode(0x101, codec.encode_state(1, 0, 1e3, 1e3, 1e3, 0)).values
    lo = codec.decode(0x101, codec.encode_state(1, 0, -1e3, -1e3, -1e3, 0)).values
    for key in ("y_m", "vx_mps", "vy_mps"):
        _, vmin, vmax = STATE_SIGNALS[key]
        assert hi[key] == pytest.approx(vmax, abs=EPS)
        assert lo[key] == pytest.approx(vmin, abs=EPS)


def test_nan_is_refused(codec):
    with pytest.raises(ValueError, match="vx_mps"):
        codec.encode_state(1, 0, 0, math.nan, 0, 0)
    with pytest.raises(ValueError, match="x_m"):
        codec.encode_state(1, math.inf, 0, 0, 0, 0)


def test_counter_rolls_modulo_16(codec):
    assert codec.decode(0x081, codec.encode_actuator(1, 0, 0, 17)).counter == 1


def test_x_wraps_and_unwraps(codec):
    rng = random.Random(11)
    for _ in range(500):
        x_m = rng.uniform(-5 * POSX_RANGE_M, 20 * POSX_RANGE_M)
        wrapped = codec.decode(0x105, codec.encode_state(5, x_m, 0, 0, 0, 0)).values[
            "x_wrapped_m"]
        assert 0 <= wrapped < POSX_RANGE_M
        # A receiver a few hundred metres away still recovers the absolute position.
        reference_m = x_m + rng.uniform(-900, 900)
        assert abs(unwrap_x(wrapped, reference_m) - x_m) <= 0.001 + EPS


def test_x_at_top_of_range_wraps_to_zero(codec):
    # The last half step before the range rounds up to the range itself, i.e. 0.
    for x_m in (POSX_RANGE_M - 0.0009, POSX_RANGE_M, 2 * POSX_RANGE_M - 1e-9):
        d = codec.decode(0x101, codec.encode_state(1, x_m, 0, 0, 0, 0))
        assert d.values["x_wrapped_m"] == 0.0
        assert unwrap_x(0.0, x_m) == pytest.approx(round(x_m / POSX_RANGE_M) * POSX_RANGE_M)


def test_unwrap_x_picks_nearest_turn():
    assert unwrap_x(1.0, 2 * POSX_RANGE_M) == pytest.approx(2 * POSX_RANGE_M + 1.0)
    assert unwrap_x(POSX_RANGE_M - 1.0, 2 * POSX_RANGE_M) == pytest.approx(
        2 * POSX_RANGE_M - 1.0)
    assert unwrap_x(100.0, 0.0) == 100.0


def test_crc_byte_is_e2e_crc_of_the_rest(codec):
    from fmu_setm.can_bus import e2e_crc
    data = codec.encode_state(2, 123.4, 1.0, 20.0, 0.1, 3)
    assert data[-1] == e2e_crc(0x102, data[:-1])
    data = codec.encode_actuator(2, 1234, -56, 3)
    assert data[-1] == e2e_crc(0x082, data[:-1])


def test_every_single_bit_flip_is_detected(codec):
    rng = random.Random(3)
    receiver = E2EReceiver(codec)
    flips = 0
    for i in range(200):
        n = rng.randrange(1, MAX_VEHICLES + 1)
        frames = [
            (actuator_frame_id(n), codec.encode_actuator(
                n, rng.uniform(-40000, 40000), rng.uniform(-40000, 40000), i)),
            (state_frame_id(n), codec.encode_state(
                n, rng.uniform(0, 5000), rng.uniform(-12, 32), rng.uniform(-6, 40),
                rng.uniform(-3, 3), i)),
        ]
        for frame_id, data in frames:
            for bit in range(8 * len(data)):
                bad = bytearray(data)
                bad[bit // 8] ^= 1 << (bit % 8)
                assert codec.decode(frame_id, bytes(bad)).crc_ok is False
                assert receiver.accept(frame_id, bytes(bad)) is None
                flips += 1
    assert receiver.drops_crc == flips
    assert receiver.accepted == 0


def test_frame_under_another_id_fails_crc(codec):
    data = codec.encode_actuator(1, 500, 0, 0)
    assert codec.decode(0x081, data).crc_ok
    assert not codec.decode(0x082, data).crc_ok


def test_decode_unknown_and_malformed(codec):
    assert codec.decode(0x7FF, bytes(8)) is None
    assert codec.decode(0x081 + MAX_VEHICLES, bytes(6)) is None
    short = codec.decode(0x101, bytes(5))
    assert short.crc_ok is False and short.values == {} and short.counter is None


def test_encode_unknown_vehicle(codec):
    with pytest.raises(ValueError, match=f"vehicle {MAX_VEHICLES + 1}"):
        codec.encode_actuator(MAX_VEHICLES + 1, 0, 0, 0)


# --- counters and the E2E receiver -----------------------------------------------------

def test_tx_counter_rolls_per_frame_id():
    tx = TxCounter()
    assert [tx.next(0x101) for _ in range(18)] == list(range(16)) + [0, 1]
    assert tx.next(0x102) == 0


def _stream(codec, n, counters, vehicle=1):
    return [(state_frame_id(vehicle), codec.encode_state(vehicle, 10.0 * k, 0, 20, 0, c))
            for k, c in enumerate(counters, start=n)]


def test_in_order_stream_accepted(codec):
    rx = E2EReceiver(codec)
    frames = _stream(codec, 0, [i % 16 for i in range(40)])
    assert all(rx.accept(fid, data) is not None for fid, data in frames)
    s = rx.stats()
    assert {k: s[k] for k in ("accepted", "drops_crc", "drops_counter", "lost", "unknown", "superseded",
                              "ok_some_lost", "repeated", "wrong_sequence", "resyncs", "timeouts")} == \
        {"accepted": 40, "drops_crc": 0, "drops_counter": 0, "lost": 0, "unknown": 0, "superseded": 0,
         "ok_some_lost": 0, "repeated": 0, "wrong_sequence": 0, "resyncs": 0, "timeouts": 0}
    assert s["by_kind"] == {}


def test_first_frame_accepted_with_any_counter(codec):
    rx = E2EReceiver(codec)
    assert rx.accept(*_stream(codec, 0, [9])[0]) is not None


def test_duplicate_dropped_and_counted(codec):
    rx = E2EReceiver(codec)
    f0, f1, f2 = _stream(codec, 0, [0, 1, 2])
    assert rx.accept(*f0) and rx.accept(*f1)
    assert rx.accept(*f1) is None
    assert rx.drops_counter == 1
    assert rx.accept(*f2) is not None
    assert (rx.accepted, rx.lost) == (3, 0)


def test_bad_crc_dropped_and_next_good_frame_accepted(codec):
    rx = E2EReceiver(codec)
    f0, f1, f2 = _stream(codec, 0, [0, 1, 2])
    assert rx.accept(*f0)
    bad = bytearray(f1[1])
    bad[-1] ^= 0xFF
    assert rx.accept(f1[0], bytes(bad)) is None
    assert rx.drops_crc == 1
    got = rx.accept(*f2)
    assert got is not None and got.counter == 2
    # The corrupted frame never reached the application: it is lost too.
    assert (rx.accepted, rx.lost, rx.drops_counter) == (2, 1, 0)


def test_gap_within_window_counted_as_lost(codec):
    rx = E2EReceiver(codec, max_delta=3)
    for fid, data in _stream(codec, 0, [14, 15, 1, 4]):  # gaps: 0 missing, 2 and 3 missing
        assert rx.accept(fid, data) is not None
    assert (rx.accepted, rx.lost) == (4, 3)


def test_jump_beyond_window_dropped_then_resynchronised(codec):
    rx = E2EReceiver(codec)  # max_delta 2
    frames = _stream(codec, 0, [0, 1, 7, 8, 9])
    results = [rx.accept(fid, data) is not None for fid, data in frames]
    assert results == [True, True, False, True, True]
    assert (rx.drops_counter, rx.accepted, rx.lost) == (1, 4, 0)


def test_streams_are_checked_per_frame_id(codec):
    rx = E2EReceiver(codec)
    a = _stream(codec, 0, [0, 1, 2], vehicle=1)
    b = _stream(codec, 0, [5, 6, 7], vehicle=2)
    for fa, fb in zip(a, b):
        assert rx.accept(*fa) and rx.accept(*fb)
    assert rx.accepted == 6 and rx.drops_counter == 0


def test_receiver_never_raises_on_garbage(codec):
    rng = random.Random(5)
    rx = E2EReceiver(codec)
    ids = codec.frame_ids + (0x000, 0x7FF, 0x200)
    for _ in range(3000):
        rx.accept(rng.choice(ids), rng.randbytes(rng.randrange(0, 9)))
    s = rx.stats()
    # every frame ends in exactly one of these
    assert s["accepted"] + s["drops_crc"] + s["drops_counter"] + s["unknown"] == 3000


def test_receive_can_message(codec):
    import can
    rx = E2EReceiver(codec)
    data = codec.encode_actuator(1, 1, 2, 0)
    assert rx.receive(can.Message(arbitration_id=0x081, data=data, is_extended_id=False))
    assert rx.receive(can.Message(arbitration_id=0x081, data=data, is_extended_id=True)) is None
    assert rx.unknown == 1


def test_receiver_rejects_bad_window():
    with pytest.raises(ValueError):
        E2EReceiver(max_delta=0)
    with pytest.raises(ValueError):
        E2EReceiver(max_delta=16)


def test_superseded_frames_move_the_counter_reference_on(codec):
    """A one-frame mailbox overwrote two frames (counters 1 and 2): the one read next
    (3) continues the stream; without the note it would be refused as a jump of 3."""
    frames = _stream(codec, 0, [0, 1, 2, 3, 4])
    noted, plain = E2EReceiver(codec), E2EReceiver(codec)
    for rx in (noted, plain):
        assert rx.accept(*frames[0]) is not None
    noted.superseded(frames[0][0], 2)
    assert noted.accept(*frames[3]) is not None
    assert plain.accept(*frames[3]) is None
    assert noted.stats()["superseded"] == 2 and noted.stats()["lost"] == 0
    # a real loss behind the overwritten frames is still seen
    noted.superseded(frames[0][0], 0)
    assert noted.accept(*_stream(codec, 5, [5])[0]) is not None and noted.lost == 1
