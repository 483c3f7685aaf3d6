"""Response-time analysis (Davis et al. 2007) on examples worked by hand, and properties."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from fmu_setm.can_bus.rta import MAX_FRAME_BITS, Message, analyse, response_times, schedulable
from fmu_setm.can_bus.timing import worst_case_bits

BITRATE_BPS = 125_000      # tau_bit = 8 us

# Seven data bytes with an 11-bit id: worst case 47 + 56 + floor((34 + 56 - 1) / 4)
# = 103 + 22 = 125 bits, exactly 1 ms at 125 kbit/s.
assert worst_case_bits(7) == 125


def _davis_example(deadline_c_s=None):
    # Davis et al. 2007's example of the flaw: A, B, C in priority order, periods 2.5,
    # 3.5, 3.5 ms, transmission time 1 ms each, no jitter.
    return [Message(0x001, 2.5e-3, 7), Message(0x002, 3.5e-3, 7), Message(0x003, 3.5e-3, 7, deadline_s=deadline_c_s)]


def test_davis_example_by_hand():
    # Times in ms; C = 1, tau = 0.008.
    # A: B_A = max(C_B, C_C) = 1. Busy period t = 1 + ceil(t/2.5): 1 -> 2 -> 2, Q_A = 1.
    #    q = 0: w = B_A = 1 (no higher priority), R_A = 1 + 1 = 2.
    # B: B_B = C_C = 1. t = 1 + ceil(t/2.5) + ceil(t/3.5): 1 -> 3 -> 4 -> 5 -> 5, Q_B = 2.
    #    q = 0: w = 1 + ceil((w + 0.008)/2.5): 1 -> 2 -> 2, R = 2 + 1 = 3.
    #    q = 1: w = 2 + ceil((w + 0.008)/2.5): 2 -> 3 -> 4 -> 4, R = 4 - 3.5 + 1 = 1.5.
    #    R_B = 3.
    # C: lowest, B_C = 0. Utilisation 0.4 + 2/3.5 = 0.971.
    #    t = ceil(t/2.5) + 2 ceil(t/3.5): 1 -> 3 -> 4 -> 6 -> 7 -> 7, Q_C = ceil(7/3.5) = 2.
    #    q = 0: w = ceil((w + 0.008)/2.5) + ceil((w + 0.008)/3.5): 0 -> 2 -> 2,
    #           R = 2 + 1 = 3 (all Tindell's analysis looks at).
    #    q = 1: w = 1 + ceil((w + 0.008)/2.5) + ceil((w + 0.008)/3.5):
    #           1 -> 3 -> 4 -> 5 -> 6 -> 6 (at w = 5 the third A, queued at 5.0, still
    #           wins: 5.008/2.5 > 2), R = 6 - 3.5 + 1 = 3.5.
    #    R_C = 3.5, from the second instance: A 0-1, B 1-2, C 2-3, A 3-4, B 4-5, A 5-6,
    #    C 6-7 for the instance queued at 3.5.
    a = analyse(_davis_example(), BITRATE_BPS)
    assert a[0x001].response_s == pytest.approx(2e-3)
    assert a[0x002].response_s == pytest.approx(3e-3)
    assert a[0x003].response_s == pytest.approx(3.5e-3)
    assert (a[0x001].busy_period_s, a[0x002].busy_period_s, a[0x003].busy_period_s) == \
        pytest.approx((2e-3, 5e-3, 7e-3))
    assert (a[0x003].instances, a[0x003].critical_instance) == (2, 1)
    assert a[0x003].blocking_s == 0
    assert a[0x001].blocking_s == pytest.approx(1e-3)


def test_first_instance_only_is_optimistic():
    # With a deadline of 3.25 ms message C passes a first-instance check (3 ms) but not
    # the revised analysis (3.5 ms); with its period as deadline it just meets it.
    assert schedulable(_davis_example(3.25e-3), BITRATE_BPS) == {0x001: True, 0x002: True, 0x003: False}
    assert all(schedulable(_davis_example(), BITRATE_BPS).values())


def test_jitter_by_hand():
    # A: T = 2 ms, J = 0.5 ms; B: T = 4 ms; 1 ms frames. Times in ms.
    # A: B_A = 1. t = 1 + ceil((t + 0.5)/2): 1 -> 2 -> 3 -> 3, Q_A = ceil(3.5/2) = 2.
    #    q = 0: w = 1, R = 0.5 + 1 + 1 = 2.5;  q = 1: w = 2, R = 0.5 + 2 - 2 + 1 = 1.5.
    # B: B_B = 0. t = ceil((t + 0.5)/2) + ceil(t/4): 1 -> 2 -> 3 -> 3, Q_B = 1.
    #    q = 0: w = ceil((w + 0.5 + 0.008)/2): 0 -> 1 -> 1, R = 1 + 1 = 2.
    r = response_times([Message(0x010, 2e-3, 7, jitter_s=0.5e-3), Message(0x020, 4e-3, 7)], BITRATE_BPS)
    assert r == {0x010: pytest.approx(2.5e-3), 0x020: pytest.approx(2e-3)}


def test_unknown_lower_priority_traffic_blocks():
    # One message alone: no blocking, R = C. With unknown traffic below it, a maximal
    # frame (8 bytes, 29-bit id, 160 bits = 1.28 ms) may have just started: R = 1.28 + 1.
    alone = [Message(0x001, 10e-3, 7)]
    assert response_times(alone, BITRATE_BPS) == {0x001: pytest.approx(1e-3)}
    assert MAX_FRAME_BITS == 160
    assert response_times(alone, BITRATE_BPS, blocking_bits=MAX_FRAME_BITS) == {0x001: pytest.approx(2.28e-3)}


def test_overload_is_unbounded():
    # Three 1 ms frames every 2.5 ms: utilisation 0.4, 0.8, 1.2 down the priorities.
    r = response_times([Message(i, 2.5e-3, 7) for i in (1, 2, 3)], BITRATE_BPS)
    assert r[1] is not None and r[2] is not None
    assert r[3] is None
    assert schedulable([Message(i, 2.5e-3, 7) for i in (1, 2, 3)], BITRATE_BPS)[3] is False


def test_priority_follows_arbitration():
    # A standard frame beats an extended one with the same 11 base bits; order of the
    # input does not matter.
    std, ext = Message(0x100, 5e-3, 8), Message(0x100 << 18, 5e-3, 8, extended=True)
    a = analyse([ext, std], 500_000)
    assert list(a) == [0x100, 0x100 << 18]
    assert a[0x100].blocking_s == pytest.approx(worst_case_bits(8, extended=True) / 500_000)
    assert a[0x100 << 18].blocking_s == 0


def test_invalid_input():
    with pytest.raises(ValueError):
        Message(0x800, 1e-3)
    with pytest.raises(ValueError):
        Message(0x1, 0.0)
    with pytest.raises(ValueError):
        response_times([Message(0x1, 1e-3), Message(0x1, 2e-3)], 500_000)
    with pytest.raises(ValueError):
        response_times([Message(0x1, 1e-3)], 0)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.integers(4, 200), min_size=1, max_size=6), st.integers(0, 8))
def test_response_at_least_own_frame_and_monotone_in_priority(periods_100us, n_bytes):
    # Equal-length frames, no jitter, any periods: each response time is at least the
    # frame's own transmission time, and a lower priority never answers faster.
    msgs = [Message(i + 1, p * 1e-4, n_bytes) for i, p in enumerate(periods_100us)]
    a = analyse(msgs, 500_000)
    previous = 0.0
    for m in msgs:
        r = a[m.frame_id].response_s
        if r is None:
            # unbounded from here down: every lower message shares the overload
            assert all(a[k.frame_id].response_s is None for k in msgs if k.frame_id > m.frame_id)
            break
        assert r >= worst_case_bits(n_bytes) / 500_000 - 1e-15
        assert r >= previous - 1e-15
        previous = r
