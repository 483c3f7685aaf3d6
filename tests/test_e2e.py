"""The E2E receiver with AUTOSAR E2E semantics (can_bus.e2e): the counter reference moves
only with an accepted frame, a gap within max_delta is "OK, some lost", a real jump of
the sender is followed after sync_frames continuing frames, a freshness timeout sees
what a 4-bit counter cannot (a loss of 16 frames), and no frame raises."""

import random

import can
import pytest

from fmu_setm.can_bus.codec import COUNTER_MODULO, FrameCodec
from fmu_setm.can_bus.dbc import actuator_frame_id, state_frame_id
from fmu_setm.can_bus.e2e import (ERROR, OK, OK_SOME_LOST, REPEATED, UNKNOWN, WRONG_SEQUENCE, E2EReceiver,
                         TxCounter)
from fmu_setm.can_bus.frames import KINDS
from fmu_setm.can_bus.keys import derive_keys, sending_nodes
from fmu_setm.can_bus.protection import make_protection

CODEC = FrameCodec()
FID = actuator_frame_id(2)
DT_S = 0.001


def cmd(k: int, counter: int) -> bytes:
    """Command number k (its force tells it apart) with alive counter `counter`."""
    return CODEC.encode_actuator(2, float(k % 30000), 0.0, counter % COUNTER_MODULO)


def forged(counter: int) -> bytes:
    # a force no genuine command in these tests carries
    return CODEC.encode_actuator(2, -31000.0, 0.0, counter % COUNTER_MODULO)


def test_each_status_and_its_count():
    rx = E2EReceiver(CODEC, max_delta=3)
    seq = [(0, OK), (1, OK), (3, OK_SOME_LOST), (3, REPEATED), (12, WRONG_SEQUENCE), (4, OK),
           (7, OK_SOME_LOST)]
    got = [rx.check(FID, cmd(k, c))[0] for k, (c, _) in enumerate(seq)]
    assert got == [s for _, s in seq]
    bad = bytearray(cmd(99, 8))
    bad[0] ^= 0x10
    assert rx.check(FID, bytes(bad)) == (ERROR, None)
    assert rx.check(FID, cmd(0, 8)[:-1]) == (ERROR, None)            # wrong length
    assert rx.check(0x7EF, bytes(8)) == (UNKNOWN, None)
    s = rx.stats()
    assert (s["accepted"], s["ok_some_lost"], s["repeated"], s["wrong_sequence"]) == (5, 2, 1, 1)
    assert (s["lost"], s["drops_counter"], s["drops_crc"], s["unknown"]) == (1 + 2, 2, 2, 1)


def test_a_rejected_frame_does_not_move_the_reference():
    # the old receiver took 9 as its reference here and refused the genuine 2
    rx = E2EReceiver(CODEC)
    assert rx.accept(FID, cmd(0, 0)) and rx.accept(FID, cmd(1, 1))
    for c in (9, 1, 5):                    # wrong sequence, repeated, wrong sequence
        assert rx.accept(FID, forged(c)) is None
    got = rx.accept(FID, cmd(2, 2))
    assert got is not None and got.values["force_x_n"] == 2.0
    assert rx.stats()["resyncs"] == 0 and rx.lost == 0


@pytest.mark.parametrize("offset", [0] + list(range(3, COUNTER_MODULO)))
def test_an_injector_counting_0_1_2_costs_the_genuine_stream_nothing(offset):
    """The attack of the issue, at one forged frame between two genuine ones: a node
    counting 0, 1, 2, ... from its start, `offset` behind or ahead of the genuine stream
    (outside 1..max_delta). Every genuine frame is accepted, no forged one."""
    rx = E2EReceiver(CODEC)                    # max_delta 2, sync_frames 2
    genuine = 2000
    applied = []
    for k in range(genuine):
        t_s = k * DT_S
        got = rx.accept(FID, cmd(k, k), t_s)
        if got is not None:
            applied.append(got.values["force_x_n"])
        assert rx.accept(FID, forged(k + offset), t_s + DT_S / 2) is None
    assert applied == [float(k) for k in range(genuine)]
    s = rx.stats()
    assert s["accepted"] == genuine and s["lost"] == 0 and s["resyncs"] == 0
    assert s["repeated"] + s["wrong_sequence"] == s["drops_counter"] == genuine
    assert s["repeated"] == (genuine if offset == 0 else 0)


def test_what_e2e_cannot_stop_an_injector_in_step():
    """E2E is against faults: an injector whose counter runs 1 ahead of the genuine
    stream is indistinguishable from it (test_secoc's forgeries are stopped by the MAC)."""
    rx = E2EReceiver(CODEC)
    taken = 0
    for k in range(100):
        rx.accept(FID, cmd(k, k))
        got = rx.accept(FID, forged(k + 1))
        taken += got is not None
    assert taken == 100
    assert rx.stats()["repeated"] == 99       # the genuine frames it pre-empted


def test_a_sender_that_really_jumped_is_followed_after_sync_frames():
    for sync_frames in (1, 2, 3, 5):
        rx = E2EReceiver(CODEC, sync_frames=sync_frames)
        for k in range(10):
            assert rx.accept(FID, cmd(k, k))
        # the sender restarts at 0 (from 9: a jump of 7)
        got = [rx.accept(FID, cmd(100 + k, k)) is not None for k in range(8)]
        assert got == [False] * (sync_frames - 1) + [True] * (9 - sync_frames)
        s = rx.stats()
        assert s["resyncs"] == 1 and s["wrong_sequence"] == sync_frames - 1


def test_a_chain_is_broken_by_any_other_good_frame():
    rx = E2EReceiver(CODEC)
    rx.accept(FID, cmd(0, 0))
    # 8 and 9 would continue each other, but a repeated frame comes between them
    assert rx.accept(FID, forged(8)) is None
    assert rx.accept(FID, forged(0)) is None
    assert rx.accept(FID, forged(9)) is None
    assert rx.accept(FID, forged(10)) is not None     # 9, 10: two continuing frames
    assert rx.stats()["resyncs"] == 1


def _lossy_stream(loss, n, seed):
    rng = random.Random(seed)
    return [k for k in range(n) if rng.random() >= loss]


def test_half_the_frames_lost_max_delta_14_accepts_every_frame_that_arrives():
    """50 % random loss, frames every 1 ms: a counter step of up to 14 is "OK, some
    lost"; the rarer longer gaps (15 or more frames: the counter may have wrapped) are
    what the freshness timeout is for, set just past 14 frame periods."""
    arrived = _lossy_stream(0.5, 20_000, seed=11)
    gaps = [b - a - 1 for a, b in zip(arrived, arrived[1:])]
    long_gaps = sum(1 for g in gaps if g >= 14)
    assert long_gaps > 0                    # the seed's stream has some (this one: a few)
    rx = E2EReceiver(CODEC, max_delta=14, freshness_timeout_s=14.5 * DT_S)
    for k in arrived:
        assert rx.accept(FID, cmd(k, k), k * DT_S) is not None, k
    s = rx.stats()
    assert s["accepted"] == len(arrived) and s["drops_counter"] == 0
    assert s["lost"] == sum(g for g in gaps if g < 14)
    assert s["ok_some_lost"] == sum(1 for g in gaps if 0 < g < 14)
    assert s["timeouts"] == long_gaps
    # the constructor's default (the paper's numbers) refuses the newest command after
    # a gap beyond 2 frames unless the next frame continues it
    strict = E2EReceiver(CODEC)
    accepted = sum(strict.accept(FID, cmd(k, k)) is not None for k in arrived)
    assert accepted < len(arrived)
    assert strict.stats()["wrong_sequence"] + strict.stats()["repeated"] == len(arrived) - accepted


def test_a_loss_of_exactly_16_frames_is_seen_by_the_freshness_timeout():
    frames = [k for k in range(60) if not 20 <= k < 36]        # 16 lost: the counter wraps
    blind = E2EReceiver(CODEC)
    timed = E2EReceiver(CODEC, freshness_timeout_s=5.5 * DT_S)
    for k in frames:
        assert blind.accept(FID, cmd(k, k), k * DT_S) is not None
    assert blind.stats()["lost"] == 0                           # invisible to the counter
    stale_at = []
    for k in range(60):
        t_s = k * DT_S
        if timed.stale(FID, t_s):
            stale_at.append(k)
        if k in frames:
            assert timed.accept(FID, cmd(k, k), t_s) is not None
    # last accepted at k = 19: stale once more than 5.5 ms passed, until k = 36 arrives
    assert stale_at == list(range(25, 37))
    assert not timed.stale(FID, 36 * DT_S) and timed.stats()["timeouts"] == 1


def test_after_a_timeout_the_next_good_frame_starts_afresh():
    rx = E2EReceiver(CODEC, freshness_timeout_s=0.1)
    assert rx.accept(FID, cmd(0, 0), 0.0)
    assert rx.accept(FID, cmd(1, 9), 0.05) is None              # wrong sequence, in time
    assert rx.accept(FID, cmd(2, 9), 0.5) is not None           # stale: taken afresh
    assert rx.accept(FID, cmd(3, 10), 0.51) is not None
    assert rx.stats()["timeouts"] == 1


def test_without_times_no_timeout_and_one_argument_receive_works():
    rx = E2EReceiver(CODEC, freshness_timeout_s=0.001)
    msg = can.Message(arbitration_id=FID, data=cmd(0, 0), is_extended_id=False, timestamp=0.0)
    assert rx.receive(msg) is not None
    assert not rx.stale(FID, 10.0)     # accepted without a time: nothing to age
    later = can.Message(arbitration_id=FID, data=cmd(1, 1), is_extended_id=False, timestamp=50.0)
    assert rx.receive(later) is not None and rx.stats()["timeouts"] == 0


def test_superseded_frames_move_the_reference():
    rx = E2EReceiver(CODEC)
    rx.accept(FID, cmd(0, 0))
    rx.superseded(FID, 5)                    # 1..5 overwritten in the mailbox
    assert rx.check(FID, cmd(6, 6))[0] == OK
    assert rx.stats()["superseded"] == 5 and rx.lost == 0


def test_max_delta_is_1_to_14():
    for bad in (0, 15, 16):
        with pytest.raises(ValueError, match="max_delta"):
            E2EReceiver(CODEC, max_delta=bad)
    assert E2EReceiver(CODEC, max_delta=14).max_delta == 14
    assert E2EReceiver().max_delta == 2


def _odd_messages(rng):
    yield can.Message(arbitration_id=0x1ABCDE, data=bytes(8), is_extended_id=True)
    yield can.Message(arbitration_id=FID, is_remote_frame=True, dlc=6, is_extended_id=False)
    yield can.Message(arbitration_id=FID, is_error_frame=True)
    yield can.Message(arbitration_id=FID, data=bytes(64), is_fd=True, is_extended_id=False)
    yield can.Message(arbitration_id=0x900, data=bytes(8), is_extended_id=False)       # id > 11 bits
    yield can.Message(arbitration_id=FID, data=bytes(12), is_extended_id=False,
                      check=False)                                                         # 12 bytes classic
    for _ in range(2000):
        fd = rng.random() < 0.3
        yield can.Message(arbitration_id=rng.choice([FID, state_frame_id(1), rng.randrange(0, 0x20000000)]),
                          data=rng.randbytes(rng.choice([0, 6, 8, 12, 16, 64]) if fd else rng.randrange(0, 9)),
                          is_extended_id=rng.random() < 0.2, is_fd=fd,
                          is_remote_frame=rng.random() < 0.05 and not fd,
                          is_error_frame=rng.random() < 0.05, check=False)


@pytest.mark.parametrize("mode", ["none", "e2e", "secoc"])
def test_no_frame_raises_and_other_kinds_are_counted_by_kind(mode):
    rng = random.Random(3)
    keys = derive_keys(1, sending_nodes(4)) if mode == "secoc" else None
    rx = make_protection(mode, codec=CODEC, keys=keys).receiver()
    n = 0
    for msg in _odd_messages(rng):
        rx.receive(msg, 1.0)
        n += 1
    s = rx.stats()
    assert set(s["by_kind"]) <= set(KINDS) and "classic" not in s["by_kind"]
    assert {"extended", "remote", "error", "fd", "malformed"} <= set(s["by_kind"])
    assert s["unknown"] >= sum(s["by_kind"].values())
    # every frame is accounted for exactly once
    refused = s.get("auth_failures", 0) + s.get("replays", 0) + s.get("no_key", 0)
    assert s["accepted"] + s["drops_crc"] + s["drops_counter"] + s["unknown"] + refused == n
    if mode == "secoc":
        assert s["auth_failures"] > 0 and len(rx.alarms) == s["auth_failures"] + s["replays"]


def test_tx_counter_still_rolls():
    tx = TxCounter()
    assert [tx.next(FID) for _ in range(17)] == list(range(16)) + [0]


# ---- a stream's first frame (issue 23, item 7) -------------------------------------------------

def test_a_first_frame_expected_from_the_start_gets_the_check_every_later_one_gets():
    """expect_from_start: the sender starts at counter 0, so the first frame must carry 0
    (or 1 after one lost); any other counter is a WRONG_SEQUENCE, followed once the next
    frame continues it (a sender that started before the receiver)."""
    rx = E2EReceiver(CODEC)
    rx.expect_from_start([FID])
    assert rx.check(FID, forged(7)) == (WRONG_SEQUENCE, None)
    status, dec = rx.check(FID, cmd(1, 8))                 # the stream it joined: followed
    assert status == OK and dec.values["force_x_n"] == 1.0
    fresh = E2EReceiver(CODEC)
    fresh.expect_from_start([FID])
    assert fresh.check(FID, cmd(0, 0))[0] == OK
    late = E2EReceiver(CODEC)
    late.expect_from_start([FID])
    assert late.check(FID, cmd(0, 1))[0] == OK_SOME_LOST     # counter 0 lost


def test_random_frame_words_are_taken_as_a_first_frame_no_more_often_than_as_a_later_one():
    """The FMI 2.0 bus FMU's gateway fed random words (the issue: forces of 24,229 N taken
    as a first frame, one random CRC in 256 matching): with the reference before counter
    0, a random frame passes as often as one after a genuine stream, about one in 2,048
    (CRC, and a counter within max_delta), not one in 256."""
    from fmu_setm.nodes.gateway import Gateway
    rng = random.Random(23)
    n = 40_000
    first = later = 0
    for _ in range(n):
        data = bytes(rng.getrandbits(8) for _ in range(6))
        gw = Gateway(2, lambda i, fx, fy: None, codec=CODEC)      # what every runtime's gateway does
        gw.on_frame(can.Message(arbitration_id=FID, data=data, is_extended_id=False), 0.0)
        first += len(gw.applied)
    rx = E2EReceiver(CODEC)
    for k in range(n):
        rx.check(FID, cmd(k, 5))                                 # a genuine reference, counter 5
        data = bytes(rng.getrandbits(8) for _ in range(6))
        later += rx.check(FID, data)[1] is not None
        rx._last_counter[FID] = 5
    crc_only = n / 256
    assert first < crc_only / 3 and later < crc_only / 3, (first, later)
    assert abs(first - later) <= 4 * (n / 2048) ** 0.5 + 4, (first, later)
