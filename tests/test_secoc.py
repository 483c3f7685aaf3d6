"""AUTOSAR SecOC on the platoon's frames (can_bus.secoc, can_bus.keys, can_bus.protection,
fmu_setm_secoc.dbc): forgeries and replays are refused and alarmed, loss is survived,
rejected frames never move the freshness, the MAC is the standard one, the keys never
show."""

import copy
import json
import logging
import random
import os
import stat
import subprocess
import sys
from pathlib import Path

import can
import cantools
import pytest
from cantools.autosar.secoc import apply_authenticator
from cryptography.hazmat.primitives import cmac
from cryptography.hazmat.primitives.ciphers import algorithms

from fmu_setm.can_bus.codec import FrameCodec
from fmu_setm.can_bus.dbc import (DBC_VEHICLES, SECOC_DBC_PATH, actuator_frame_id, build_database, secoc_dbc_text,
                         state_frame_id)
from fmu_setm.can_bus.keys import (MAX_KEY_FILE_BYTES, KeyRing, derive_keys, generate_keys, load_keys, scenario_keys, sending_nodes,
                          write_keys)
from fmu_setm.can_bus.protection import frame_bits_per_kind, make_protection
from fmu_setm.can_bus.secoc import AUTH_FAILURE, REPLAY, SecuredFrames, cmac_aes128, secure_frame, secured_message
from fmu_setm.can_bus.timing import fd_frame_bits, frame_bits

from cli_text import messages

CODEC = FrameCodec()
NODES = sending_nodes(4)
KEYS = derive_keys(7, NODES)
FID = actuator_frame_id(2)
SID = state_frame_id(3)
DT_S = 0.001


def protection(**kw):
    # the counter scheme: most tests here are about the counter and its resynchronisation;
    # the time-based freshness (the scenarios' default) has its tests at the end
    kw.setdefault("freshness", "counter")
    return make_protection("secoc", codec=CODEC, keys=KEYS, **kw)


def cmd(k: int) -> bytes:
    return CODEC.encode_actuator(2, float(k % 30000), 0.0, k % 16)


def genuine_stream(n, prot=None):
    tx = (prot or protection()).sender("ECU_2")
    return [tx.message(FID, cmd(k), k * DT_S) for k in range(n)]


# ---- the MAC is the standard one --------------------------------------------------------

RFC4493_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
RFC4493_M = bytes.fromhex("6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e51"
                          "30c81c46a35ce411e5fbc1191a0a52eff69f2445df4f9b17ad2b417be66c3710")


@pytest.mark.parametrize("length, mac", [
    (0, "bb1d6929e95937287fa37d129b756746"),
    (16, "070a16b46b4d4144f79bdd9dd04a287c"),
    (40, "dfa66747de9ae63030ca32611497c827"),
    (64, "51f0bebf7e3b9d92fc49741779363cfe"),
])
def test_cmac_is_aes128_cmac_of_rfc4493(length, mac):
    assert cmac_aes128(RFC4493_KEY, RFC4493_M[:length]).hex() == mac


def test_frame_layout_against_an_independent_computation_and_cantools():
    """bytes 0..7 the PDU zero-padded, 8..9 the low 16 bits of the freshness value
    big-endian, 10..15 the first 48 bits of CMAC(key, id16 || PDU8 || FV64) — computed
    here with cryptography directly, and through cantools' apply_authenticator with an
    authenticator function of the test's own."""
    tx = protection().sender("ECU_2")
    tx.skip(FID, 0x1_2345_6788)                 # a freshness value with high bits set
    pdu = cmd(42)
    fv = tx.freshness(FID)
    msg = tx.message(FID, pdu, 1.5)
    data = bytes(msg.data)
    assert msg.is_fd and msg.bitrate_switch and not msg.is_extended_id and len(data) == 16
    assert msg.timestamp == 1.5
    assert data[:6] == pdu and data[6:8] == b"\0\0"
    assert int.from_bytes(data[8:10], "big") == fv & 0xFFFF
    c = cmac.CMAC(algorithms.AES(KEYS["ECU_2"]))
    c.update(FID.to_bytes(2, "big") + pdu + b"\0\0" + fv.to_bytes(8, "big"))
    assert data[10:] == c.finalize()[:6]
    db = cantools.database.load_file(str(SECOC_DBC_PATH))
    dbmsg = secured_message(copy.copy(db.get_message_by_frame_id(FID)))
    seen = []

    def fn(m, auth_data, freshness_value):
        seen.append(bytes(auth_data))
        k = cmac.CMAC(algorithms.AES(KEYS["ECU_2"]))
        k.update(bytes(auth_data))
        return k.finalize()

    assert bytes(apply_authenticator(pdu + bytes(10), dbmsg, fn, fv)) == data
    assert seen == [FID.to_bytes(2, "big") + pdu + b"\0\0" + fv.to_bytes(8, "big")]
    # and the DBC's signals are where the frame has them
    sig = db.decode_message(FID, data, decode_choices=False)
    assert sig["FreshnessValue"] == fv & 0xFFFF
    assert sig["Authenticator"] == int.from_bytes(data[10:], "big")
    assert sig["ForceX"] == 42 and sig["Counter"] == 42 % 16


def test_receiver_verifies_what_cantools_builds_for_every_freshness_region():
    rng = random.Random(1)
    rx = protection().receiver()
    frames = SecuredFrames(CODEC)
    spec = frames.get(SID)
    fv = 0
    for _ in range(300):
        fv += rng.choice([1, 2, 7, 1000, 65535, 65536, 65537])
        pdu = CODEC.encode_state(3, rng.uniform(0, 2000), rng.uniform(-5, 5), rng.uniform(0, 30), 0.0, fv % 16)
        data = secure_frame(spec, KEYS["ECU_3"], pdu, fv)
        got = rx.accept(SID, data, 0.0)
        assert got is not None and rx.last_freshness(SID) == fv


# ---- forgeries --------------------------------------------------------------------------

def _forge(rng, counter, mac_kind):
    """A secured ActuatorCmd_2 an attacker without the key makes: a valid inner frame
    (CRC and alive counter right), its own freshness counter, a random or zero MAC."""
    pdu = CODEC.encode_actuator(2, -31000.0, 0.0, counter % 16).ljust(8, b"\0")
    mac = bytes(6) if mac_kind == "zero" else rng.randbytes(6)
    return pdu + (counter & 0xFFFF).to_bytes(2, "big") + mac


@pytest.mark.slow
def test_ten_thousand_forgeries_without_the_key_none_accepted():
    rng = random.Random(2024)
    prot = protection()
    rx = prot.receiver()
    tx = prot.sender("ECU_2")
    applied, forged = [], 0
    for k in range(10_000):
        msg = tx.message(FID, cmd(k), k * DT_S)
        got = rx.receive(msg, k * DT_S)
        applied.append(None if got is None else got.values["force_x_n"])
        for mac_kind in ("random", "zero"):
            f = can.Message(arbitration_id=FID, data=_forge(rng, k + 1, mac_kind), is_fd=True,
                            bitrate_switch=True, is_extended_id=False)
            assert rx.receive(f, k * DT_S + DT_S / 2) is None
            forged += 1
    s = rx.stats()
    assert s["auth_failures"] == forged == 20_000 and s["replays"] == 0
    assert applied == [float(k % 30000) for k in range(10_000)]     # the genuine stream intact
    assert s["accepted"] == 10_000 and s["lost"] == 0
    assert len(rx.alarms) == forged and {a.kind for a in rx.alarms} == {AUTH_FAILURE}
    assert {a.frame_id for a in rx.alarms} == {FID}
    assert rx.alarms[0].t_s == pytest.approx(DT_S / 2)


@pytest.mark.slow
def test_ten_thousand_forgeries_with_a_wrong_key_none_accepted_with_the_right_key_all():
    wrong = make_protection("secoc", codec=CODEC, keys=derive_keys(8, NODES)).sender("ECU_2")
    right = protection().sender("ECU_2")
    rx = protection().receiver()
    for k in range(10_000):
        assert rx.receive(wrong.message(FID, cmd(k), 0.0), 0.0) is None
    assert rx.stats()["auth_failures"] == 10_000 and rx.stats()["accepted"] == 0
    assert rx.last_freshness(FID) == 0
    # the same frames with the key: every one accepted (the check is not a stub)
    for k in range(1000):
        assert rx.receive(right.message(FID, cmd(k), 0.0), 0.0) is not None
    assert rx.stats()["accepted"] == 1000


def test_a_frame_of_another_id_or_node_does_not_verify():
    """The data id is in the MAC: ECU_2's genuine frame moved to ECU_3's id fails, and
    ECU_3's key does not sign ECU_2's frames."""
    rx = protection().receiver()
    msg = genuine_stream(1)[0]
    moved = can.Message(arbitration_id=actuator_frame_id(3), data=msg.data, is_fd=True, bitrate_switch=True,
                        is_extended_id=False)
    assert rx.receive(moved, 0.0) is None and rx.stats()["auth_failures"] == 1
    with pytest.raises(ValueError, match="sent by ECU_2"):
        protection().sender("ECU_3").message(FID, cmd(0), 0.0)


def test_freshness_not_moved_by_1000_forgeries():
    rng = random.Random(5)
    prot = protection()
    tx, rx = prot.sender("ECU_2"), prot.receiver()
    for k in range(10):
        assert rx.receive(tx.message(FID, cmd(k), 0.0), 0.0) is not None
    before = rx.last_freshness(FID)
    for _ in range(1000):
        # every truncated value, far ahead and just ahead; random MACs
        f = _forge(rng, rng.choice([before + 1, before + 2, rng.randrange(1 << 16)]), "random")
        assert rx.accept(FID, f, 1.0) is None
        assert rx.last_freshness(FID) == before
    got = rx.receive(tx.message(FID, cmd(10), 1.0), 1.0)
    assert got is not None and got.values["force_x_n"] == 10.0
    assert rx.last_freshness(FID) == before + 1 and rx.stats()["lost"] == 0


def test_an_unauthenticated_frame_on_a_secured_id_is_an_auth_failure():
    """A downgrade: the classic E2E frame (valid CRC and counter) on ActuatorCmd_2's id."""
    rx = protection().receiver()
    classic = can.Message(arbitration_id=FID, data=cmd(0), is_extended_id=False)
    assert rx.receive(classic, 0.0) is None
    short_fd = can.Message(arbitration_id=FID, data=bytes(12), is_fd=True, is_extended_id=False)
    assert rx.receive(short_fd, 0.0) is None
    assert rx.stats()["auth_failures"] == 2 and len(rx.alarms) == 2


# ---- replays -----------------------------------------------------------------------------

def test_replays_of_recorded_genuine_frames_refused_counted_and_alarmed():
    prot = protection()
    rx = prot.receiver()
    recorded = genuine_stream(3000, prot)
    for k, msg in enumerate(recorded):
        assert rx.receive(msg, k * DT_S) is not None
    rng = random.Random(9)
    replayed = [rng.choice(recorded) for _ in range(2000)] + recorded[-5:]
    t0 = 10.0
    for j, msg in enumerate(replayed):
        assert rx.receive(msg, t0 + j * DT_S) is None
    s = rx.stats()
    assert s["replays"] == len(replayed) and s["auth_failures"] == 0
    assert s["accepted"] == len(recorded)
    assert [a.kind for a in rx.alarms] == [REPLAY] * len(replayed)
    assert rx.alarms[0].t_s == t0 and rx.alarms[0].frame_id == FID
    # the stream goes on after them
    tx = prot.sender("ECU_2")
    tx.skip(FID, len(recorded))
    assert rx.receive(tx.message(FID, cmd(1), 20.0), 20.0) is not None


def test_a_frame_repeated_at_once_is_a_replay():
    rx = protection().receiver()
    msg = genuine_stream(1)[0]
    assert rx.receive(msg, 0.0) is not None
    assert rx.receive(msg, 0.001) is None
    assert rx.stats()["replays"] == 1


def test_a_replay_from_before_a_truncation_epoch_is_still_a_replay():
    prot = protection()
    tx, rx = prot.sender("ECU_2"), prot.receiver()
    old = tx.message(FID, cmd(0), 0.0)               # freshness 1
    assert rx.receive(old, 0.0) is not None
    tx.skip(FID, 65536 * 3)
    assert rx.receive(tx.message(FID, cmd(1), 1.0), 1.0) is not None
    assert rx.receive(old, 2.0) is None              # its 16 bits now point 3 epochs back
    assert rx.stats()["replays"] == 1


# ---- loss and resynchronisation ---------------------------------------------------------

@pytest.mark.slow
def test_random_loss_resynchronises_and_counts_what_was_lost():
    rng = random.Random(13)
    prot = protection()
    tx, rx = prot.sender("ECU_2"), prot.receiver()
    delivered = []
    for k in range(20_000):
        msg = tx.message(FID, cmd(k), k * DT_S)
        if rng.random() < 0.5:
            continue                                  # lost on the wire
        assert rx.receive(msg, k * DT_S) is not None, k
        delivered.append(k + 1)                       # its freshness value
    s = rx.stats()
    assert s["accepted"] == len(delivered) and s["auth_failures"] == 0
    assert rx.last_freshness(FID) == delivered[-1]
    # every gap between the first frame received and the last
    assert s["lost"] == delivered[-1] - delivered[0] + 1 - len(delivered)
    assert s["resyncs"] == 0                         # all within one truncation epoch


@pytest.mark.parametrize("window", [1, 2, 16])
def test_loss_of_whole_truncation_epochs_up_to_the_resync_window(window):
    """The frame carries 16 bits of the freshness value: after losing n frames the
    receiver tries the candidates v, v + 2**16, ..., resync_window of them."""
    prot = protection(resync_window=window)
    for epochs in range(window + 1):
        tx, rx = prot.sender("ECU_2"), prot.receiver()
        assert rx.receive(tx.message(FID, cmd(0), 0.0), 0.0) is not None
        lost = epochs * 65536 + 1000
        tx.skip(FID, lost)
        got = rx.receive(tx.message(FID, cmd(1), 1.0), 1.0)
        if epochs < window:
            assert got is not None and rx.stats()["lost"] == lost
            assert rx.stats()["resyncs"] == (1 if epochs else 0)
        else:
            # beyond the window: refused, freshness kept (the freshness timeout reports it)
            assert got is None and rx.stats()["auth_failures"] == 1 and rx.last_freshness(FID) == 1


def test_stale_after_the_freshness_timeout():
    prot = protection(freshness_timeout_s=0.05)
    tx, rx = prot.sender("ECU_2"), prot.receiver()
    assert rx.receive(tx.message(FID, cmd(0), 0.0), 0.0) is not None
    assert not rx.stale(FID, 0.05) and rx.stale(FID, 0.051)
    assert rx.receive(tx.message(FID, cmd(1), 0.2), 0.2) is not None
    assert not rx.stale(FID, 0.2) and rx.stats()["timeouts"] == 1


def test_a_key_holder_with_a_bad_inner_crc_is_dropped():
    prot = protection()
    tx, rx = prot.sender("ECU_2"), prot.receiver()
    bad = bytearray(cmd(0))
    bad[-1] ^= 0x01
    assert rx.receive(tx.message(FID, bytes(bad), 0.0), 0.0) is None
    assert rx.stats()["drops_crc"] == 1 and rx.stats()["auth_failures"] == 0
    assert rx.receive(tx.message(FID, cmd(1), 0.0), 0.0) is not None


def test_rig_frames_stay_e2e_checked_and_other_kinds_are_counted():
    from fmu_setm.can_bus.dbc import position_frame_id
    rx = protection().receiver()
    pid = position_frame_id(1)
    for c in range(3):
        m = can.Message(arbitration_id=pid, data=CODEC.encode_position(1, 10.0, 0.0, c), is_extended_id=False)
        assert rx.receive(m, 0.0) is not None
    assert rx.receive(can.Message(arbitration_id=pid, data=CODEC.encode_position(1, 10.0, 0.0, 2),
                                  is_extended_id=False), 0.0) is None        # repeated counter
    assert rx.receive(can.Message(arbitration_id=0x1FFFFFF, data=bytes(16), is_fd=True), 0.0) is None
    assert rx.receive(can.Message(arbitration_id=pid, data=bytes(16), is_fd=True, is_extended_id=False), 0.0) is None
    s = rx.stats()
    assert s["accepted"] == 3 and s["repeated"] == 1 and s["by_kind"] == {"fd": 2}


# ---- the modes side by side --------------------------------------------------------------

def test_modes_none_and_e2e_send_classic_frames_as_make_message():
    from fmu_setm.can_bus.bus import make_message
    for mode in ("none", "e2e"):
        m = make_protection(mode, codec=CODEC).sender("ECU_2").message(FID, cmd(3), 0.25)
        ref = make_message(FID, cmd(3), 0.25)
        assert (m.arbitration_id, bytes(m.data), m.timestamp, m.is_fd, m.is_extended_id) == \
               (ref.arbitration_id, bytes(ref.data), ref.timestamp, False, False)


def test_mode_none_decodes_whatever_crc_and_counter():
    rx = make_protection("none", codec=CODEC).receiver()
    bad = bytearray(cmd(5))
    bad[-1] ^= 0xFF
    for data in (cmd(5), cmd(5), bytes(bad)):
        assert rx.accept(FID, data) is not None
    assert rx.accept(FID, cmd(5)[:-1]) is None
    s = rx.stats()
    assert s["accepted"] == 3 and s["drops_crc"] == 1 and rx.alarms == []


def test_bits_per_frame_with_and_without_security():
    plain = frame_bits_per_kind("e2e", vehicle=2)
    sec = frame_bits_per_kind("secoc", vehicle=2, keys=KEYS, nominal_bitrate_bps=500_000,
                              data_bitrate_bps=2_000_000)
    assert frame_bits_per_kind("none", vehicle=2) == plain
    for kind, n_bytes in (("actuator", 6), ("state", 8)):
        p, s = plain[kind], sec[kind]
        assert not p["fd"] and p["data_bytes"] == n_bytes and p["data_phase_bits"] == 0
        # classic: 47 + 8n bits before stuffing, at most a quarter of the stuffed region more
        assert 47 + 8 * n_bytes <= p["nominal_bits"] <= 47 + 8 * n_bytes + (34 + 8 * n_bytes - 1) // 4
        assert p["duration_s"] == pytest.approx(p["nominal_bits"] / 500_000)
        assert s["fd"] and s["data_bytes"] == 16
        # the data phase carries the 128 data bits, the CRC-17 field and the control bits
        assert s["data_phase_bits"] > 128 + 17
        assert s["duration_s"] == pytest.approx(s["nominal_bits"] / 500_000 + s["data_phase_bits"] / 2_000_000)
    # the same frame through the timing model
    tx = protection().sender("ECU_2")
    data = tx.secure(FID, CODEC.encode_actuator(2, 850.0, -12.0, 5))
    b = fd_frame_bits(FID, data, brs=True, nominal_bitrate_bps=500_000, data_bitrate_bps=2_000_000)
    assert (sec["actuator"]["nominal_bits"], sec["actuator"]["data_phase_bits"]) == \
           (b.arbitration_bits, b.data_phase_bits)
    assert plain["actuator"]["nominal_bits"] == frame_bits(FID, CODEC.encode_actuator(2, 850.0, -12.0, 5))


def test_secoc_needs_keys():
    with pytest.raises(ValueError, match="needs keys"):
        make_protection("secoc", codec=CODEC)
    with pytest.raises(ValueError, match="unknown security mode"):
        make_protection("aes", codec=CODEC)
    with pytest.raises(ValueError, match="no SecOC key for node ECU_9"):
        protection().sender("ECU_9")


# ---- keys --------------------------------------------------------------------------------

def _key_texts(ring):
    for node in ring:
        key = ring[node]
        yield key.hex()
        yield key.hex().upper()
        yield repr(key)[2:-1]


def test_nothing_shows_a_key(caplog, tmp_path):
    ring = generate_keys(NODES)
    prot = make_protection("secoc", codec=CODEC, keys=ring)
    objects = [ring, prot, prot.sender("ECU_1"), prot.receiver()]
    shown = [repr(o) for o in objects] + [str(o) for o in objects]
    with caplog.at_level(logging.DEBUG):
        logging.getLogger("test").info("ring %r %s", ring, ring)
    shown.append(caplog.text)
    for exc_call in (lambda: ring["ECU_9"], lambda: KeyRing({"ECU_1": ring["ECU_1"][:15]}),
                     lambda: __import__("pickle").dumps(ring)):
        with pytest.raises(Exception) as info:
            exc_call()
        shown.append(str(info.value) + repr(info.value))
    # a key file with one bad key: the error names the node, not the keys around it
    path = write_keys(ring, tmp_path / "k.json")
    data = json.loads(path.read_text())
    data["keys"]["ECU_2"] = data["keys"]["ECU_2"][:-1] + "g"
    path.write_text(json.dumps(data))
    with pytest.raises(ValueError) as info:
        load_keys(path)
    shown.append(str(info.value))
    assert "ECU_2" in shown[-1]
    for text in shown:
        for secret in _key_texts(ring):
            assert secret not in text
    assert "ECU_1" in repr(ring)


def test_key_file_round_trip_mode_0600_and_errors(tmp_path):
    ring = generate_keys(NODES)
    path = write_keys(ring, tmp_path / "keys.json")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    back = load_keys(path, NODES)
    assert dict(back) == dict(ring) and len({bytes(k) for k in back.values()}) == len(NODES) == 5
    with pytest.raises(ValueError, match="exists"):
        write_keys(ring, path)
    with pytest.raises(ValueError, match="not found"):
        load_keys(tmp_path / "none.json")
    def private(name, text):
        (tmp_path / name).write_text(text)
        os.chmod(tmp_path / name, 0o600)
    private("bad.json", "{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        load_keys(tmp_path / "bad.json")
    private("other.json", '{"keys": {}}')
    with pytest.raises(ValueError, match="not an fmu-setm key file"):
        load_keys(tmp_path / "other.json")
    short = json.loads(path.read_text())
    short["keys"]["ECU_3"] = "00" * 15
    private("short.json", json.dumps(short))
    with pytest.raises(ValueError, match="ECU_3 must be 32 hex digits"):
        load_keys(tmp_path / "short.json")
    with pytest.raises(ValueError, match="no key for ECU_5"):
        load_keys(path, sending_nodes(5))


def test_a_key_file_is_read_only_if_it_is_the_users_own_private_regular_file(tmp_path):
    """As ssh treats a private key: group- or world-readable (0644, 0666), not a regular
    file (/dev/zero was read until MemoryError, a FIFO hung), larger than a key file can
    be, or owned by another user: refused with the rule and the fix, before a byte is read."""
    ring = generate_keys(NODES)
    path = write_keys(ring, tmp_path / "keys.json")
    for mode in (0o644, 0o666, 0o640, 0o604):
        os.chmod(path, mode)
        with pytest.raises(ValueError, match=f"has mode {mode:04o}: group or others may read or change it; "
                                             f"chmod 600"):
            load_keys(path)
    os.chmod(path, 0o600)
    assert dict(load_keys(path)) == dict(ring)
    with pytest.raises(ValueError, match="is not a regular file"):
        load_keys("/dev/zero")
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    with pytest.raises(ValueError, match="is not a regular file"):
        load_keys(fifo)                       # at once: nothing writes to it
    big = tmp_path / "big.json"
    big.write_bytes(b" " * (MAX_KEY_FILE_BYTES + 1))
    os.chmod(big, 0o600)
    with pytest.raises(ValueError, match="more than a key file's"):
        load_keys(big)
    if os.geteuid() == 0:                     # only root can give a file away
        os.chown(path, 4242, -1)
        with pytest.raises(ValueError, match="belongs to user id 4242, not to this user"):
            load_keys(path)


def test_keys_generate_never_follows_a_symlink(tmp_path):
    from fmu_setm.cli import main
    victim = tmp_path / "victim.txt"
    victim.write_text("not yours to overwrite")
    link = tmp_path / "keys.json"
    link.symlink_to(victim)
    assert main(["keys", "generate", "paper", "--out", str(link), "--force"]) == 2
    assert victim.read_text() == "not yours to overwrite"
    with pytest.raises(ValueError, match="is a symbolic link; not following it"):
        write_keys(generate_keys(NODES), link, overwrite=True)


def test_derived_keys_are_for_tests_reproducible_and_distinct():
    a, b = derive_keys(7, NODES), derive_keys(7, NODES)
    assert dict(a) == dict(b) and dict(a) != dict(derive_keys(8, NODES))
    assert len({a[n] for n in NODES}) == len(NODES) == 5
    assert "tests only" in repr(a)
    assert dict(scenario_keys(4, "", 7)) == dict(a)


def test_scenario_key_file_relative_to_the_scenario_folder(tmp_path):
    ring = generate_keys(sending_nodes(3))
    write_keys(ring, tmp_path / "k.json")
    assert dict(scenario_keys(3, "k.json", 1, base_dir=tmp_path)) == dict(ring)
    with pytest.raises(ValueError, match="no key for ECU_4"):
        scenario_keys(4, "k.json", 1, base_dir=tmp_path)


def test_a_scenario_files_relative_key_file_is_found_from_any_working_directory(tmp_path, monkeypatch):
    """What `fmu-setm keys generate` promises: a relative key_file is read from the
    scenario file's folder, not from wherever the command runs."""
    from fmu_setm.nodes.security import protection_of
    from fmu_setm.scenario import load_scenario, scenario_text
    folder, elsewhere = tmp_path / "study", tmp_path / "elsewhere"
    folder.mkdir(), elsewhere.mkdir()
    ring = generate_keys(sending_nodes(4))
    write_keys(ring, folder / "keys.json")
    text, _ = scenario_text("paper")
    (folder / "sc.toml").write_text(text + '\n[security]\nmode = "secoc"\nkey_file = "keys.json"\n')
    monkeypatch.chdir(elsewhere)
    sc = load_scenario(Path("..") / "study" / "sc.toml")
    assert Path(sc.security.key_file) == (folder / "keys.json").resolve()
    tx = protection_of(sc).sender("ECU_1")
    msg = tx.message(0x081, CODEC.encode_actuator(1, 10.0, 0.0, 0), 0.0)
    # signed with the file's key: a receiver of that ring verifies it, one of other keys not
    assert make_protection("secoc", keys=ring).receiver().receive(msg, 0.0) is not None
    other = generate_keys(sending_nodes(4))
    assert make_protection("secoc", keys=other).receiver().receive(msg, 0.0) is None
    # a built-in scenario's key_file stays as written (none of them names one)
    assert load_scenario("fault-forge-cmd-secoc").security.key_file == ""


def test_cli_keys_generate(tmp_path):
    from fmu_setm.cli import main
    out = tmp_path / "keys.json"
    assert main(["keys", "generate", "paper", "--out", str(out)]) == 0
    assert stat.S_IMODE(out.stat().st_mode) == 0o600
    ring = load_keys(out, sending_nodes(4))
    assert main(["keys", "generate", "paper", "--out", str(out)]) == 2      # never overwritten silently
    assert dict(load_keys(out)) == dict(ring)
    assert main(["keys", "generate", "paper", "--out", str(out), "--force"]) == 0
    assert dict(load_keys(out)) != dict(ring)                                 # fresh random keys
    assert stat.S_IMODE(out.stat().st_mode) == 0o600


# ---- the secured DBC ---------------------------------------------------------------------

def test_secoc_dbc_is_the_generator_output_and_loads():
    with open(SECOC_DBC_PATH, encoding="utf-8", newline="") as f:
        assert f.read() == secoc_dbc_text()
    db = cantools.database.load_file(str(SECOC_DBC_PATH))
    plain = build_database()
    assert [m.frame_id for m in db.messages] == [m.frame_id for m in plain.messages]
    for v in (1, DBC_VEHICLES):
        for fid in (actuator_frame_id(v), state_frame_id(v)):
            m, p = db.get_message_by_frame_id(fid), plain.get_message_by_frame_id(fid)
            assert m.is_fd and m.length == 16 and m.senders == p.senders
            assert {s.name for s in m.signals} == {s.name for s in p.signals} | {"FreshnessValue", "Authenticator"}
            for s in p.signals:
                t = m.get_signal_by_name(s.name)
                assert (t.start, t.length, t.byte_order, t.scale, t.offset) == \
                       (s.start, s.length, s.byte_order, s.scale, s.offset)
    assert not db.get_message_by_name("RigClock").is_fd


def test_cantools_decode_cli_decodes_a_secured_fd_candump_line():
    tx = protection().sender("ECU_2")
    tx.skip(FID, 0x10000 + 0x1233)
    msg = tx.message(FID, CODEC.encode_actuator(2, 1234.0, -56.0, 7), 1.0)
    # candump -l: "##" marks CAN FD, the flags nibble 1 the bit-rate switch
    line = f"(1000000001.000000) can0 {FID:03X}##1{bytes(msg.data).hex().upper()}\n"
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", str(SECOC_DBC_PATH)], input=line,
                         capture_output=True, text=True, check=True, timeout=120).stdout
    assert "ActuatorCmd_2(" in out
    assert "ForceX: 1234 N" in out and "ForceY: -56 N" in out and "Counter: 7" in out
    assert f"FreshnessValue: {0x1234}" in out
    assert f"Authenticator: {int.from_bytes(bytes(msg.data)[10:], 'big')}" in out


# ---- what the nodes and FMUs need ---------------------------------------------------------

def test_superseded_frames_are_not_counted_lost_again():
    prot = protection()
    tx, rx = prot.sender("ECU_2"), prot.receiver()
    assert rx.receive(tx.message(FID, cmd(0), 0.0), 0.0) is not None
    for k in range(1, 4):
        tx.message(FID, cmd(k), 0.0)                 # overwritten in a one-frame mailbox
    rx.superseded(FID, 3)
    assert rx.receive(tx.message(FID, cmd(4), 0.0), 0.0) is not None
    tx.skip(FID, 2)                                  # and 2 really lost
    assert rx.receive(tx.message(FID, cmd(7), 0.0), 0.0) is not None
    s = rx.stats()
    assert (s["superseded"], s["lost"], s["accepted"]) == (3, 2, 3)


def test_senders_and_receivers_deep_copy_with_their_freshness():
    """An FMU's getFMUstate deep-copies its ECU: the copy goes on from the same
    freshness values, and the original is not touched by the copy's frames."""
    prot = protection()
    tx, rx = prot.sender("ECU_2"), prot.receiver()
    assert rx.receive(tx.message(FID, cmd(0), 0.0), 0.0) is not None
    tx2, rx2 = copy.deepcopy(tx), copy.deepcopy(rx)
    m = tx2.message(FID, cmd(1), 0.0)
    assert rx2.receive(m, 0.0) is not None and rx2.receive(m, 0.0) is None
    assert rx.last_freshness(FID) == 1 and tx.freshness(FID) == 2
    assert rx.receive(m, 0.0) is not None            # the original had not seen it


def test_the_rig_and_gateway_send_classic_frames_under_secoc():
    from fmu_setm.can_bus.dbc import position_frame_id
    prot = protection()
    m = prot.sender("RIG").message(position_frame_id(1), CODEC.encode_position(1, 1.0, 0.0, 0), 0.0)
    assert not m.is_fd and len(m.data) == 8
    assert prot.receiver().receive(m, 0.0) is not None
    with pytest.raises(ValueError, match="no SecOC key"):
        prot.sender("ATTACKER")


# ---- keys derived from the seed: asked for, said, never on a real bus -----------------------

def test_derived_keys_are_said_in_the_run_and_kept_in_its_summary(tmp_path):
    """A run with [security] derived_keys = true says what such keys protect against in
    its output, and summary.json keeps the line; a run with a key file says nothing."""
    import dataclasses

    from fmu_setm.scenario import load_scenario
    sc = dataclasses.replace(load_scenario("fault-forge-cmd-secoc"), duration_s=0.05)
    assert sc.security.derived_keys and not sc.security.key_file
    toml = tmp_path / "short.toml"
    from fmu_setm.scenario import scenario_text
    text, _ = scenario_text("fault-forge-cmd-secoc")
    toml.write_text(text.replace("duration_s = 25.0", "duration_s = 0.05"))
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "run", str(toml), "--out", str(tmp_path / "o"),
                           "--no-figures"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    note = "keys derived from the scenario's seed: they protect against nobody who has the scenario"
    assert note in " ".join(proc.stdout.split())
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["security"]["keys_note"] == note
    write_keys(derive_keys(1, sending_nodes(4)), tmp_path / "keys.json")
    keyed = tmp_path / "keyed.toml"
    keyed.write_text(toml.read_text().replace("derived_keys = true\n", 'key_file = "keys.json"\n'))
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", "run", str(keyed), "--out", str(tmp_path / "k"),
                           "--no-figures"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "keys derived from" not in proc.stdout
    assert json.loads((tmp_path / "k" / "summary.json").read_text())["security"]["keys_note"] is None


@pytest.mark.parametrize("call", ["run", "rig", "ecu"])
def test_no_run_on_a_real_bus_takes_keys_derived_from_the_seed(tmp_path, call):
    """In process, the rig and an ECU process on SocketCAN (a real bus) refuse SecOC with
    keys anyone with the scenario can derive, before they open the bus; exit 2, one line."""
    argv = {"run": ["run", "fault-forge-cmd-secoc", "--bus", "socketcan:vcan0", "--out", str(tmp_path / "o")],
            "rig": ["rig", "fault-forge-cmd-secoc", "--bus", "socketcan:vcan0", "--out", str(tmp_path / "o")],
            "ecu": ["ecu", "fault-forge-cmd-secoc", "--vehicle", "1", "--bus", "socketcan:vcan0"]}[call]
    proc = subprocess.run([sys.executable, "-m", "fmu_setm", *argv], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in messages(proc.stderr) if not ln.startswith("fmu-setm: note:")]
    assert len(lines) == 1 and "security.derived_keys" in lines[0] and "refused on a real bus (socketcan)" in lines[0], \
        proc.stderr


# ---- time-based freshness (the scenarios' default) ---------------------------------------

def timed(**kw):
    kw.setdefault("freshness", "time")
    return make_protection("secoc", codec=CODEC, keys=KEYS, **kw)


def test_time_based_freshness_carries_the_senders_tick_and_a_sequence_within_it():
    """FV = tick (1 ms) * 16 + the frame's number within the tick; the frame carries the
    low 16 bits: the tick modulo 4096 and the sequence."""
    tx = timed().sender("ECU_2")
    a = tx.message(FID, cmd(0), 5.0371)
    b = tx.message(FID, cmd(1), 5.0371)
    c = tx.message(FID, cmd(2), 5.0400)
    carried = [int.from_bytes(m.data[8:10], "big") for m in (a, b, c)]
    assert carried == [((5037 % 4096) << 4) | 0, ((5037 % 4096) << 4) | 1, ((5040 % 4096) << 4) | 0]
    assert tx.freshness(FID) == (5040 << 4) + 1


@pytest.mark.parametrize("loss", [0.0, 0.2, 0.9])
def test_no_genuine_frame_refused_under_loss_across_tick_wraps(loss):
    """12 s of one frame per 1 ms step (the tick wraps every 4.096 s), read 0.2 to 3 ms
    after it was sent, each lost with probability `loss`: every frame that arrives is
    taken, none is called a replay; nothing needs resynchronising."""
    rng = random.Random(int(loss * 100) + 3)
    prot = timed()
    tx, rx = prot.sender("ECU_2"), prot.receiver()
    got = 0
    for k in range(12_000):
        t = k * DT_S
        msg = tx.message(FID, cmd(k), t)
        if rng.random() < loss:
            continue
        assert rx.receive(msg, t + rng.uniform(0.0002, 0.003)) is not None, k
        got += 1
    st = rx.stats()
    assert st["accepted"] == got and st["replays"] == 0 and st["auth_failures"] == 0 and rx.alarms == []
    assert got > (1 - loss) * 12_000 * 0.95


def test_genuine_frames_a_receiver_missed_are_replays_when_sent_again_a_second_later():
    """The issue's case: the gateway misses ECU_2's commands from 10 to 11 s (60 frames);
    an attacker who recorded them sends each again 1 s later, among ECU_2's new ones
    (one every 50 ms). Time-based freshness: 0 of 60 taken, each a replay; the counter
    scheme takes those that come before the next genuine frame."""
    def attack(prot):
        rng = random.Random(5)
        tx, rx = prot.sender("ECU_2"), prot.receiver()
        for k in range(200):                          # 0 .. 10 s, every 50 ms: heard
            assert rx.receive(tx.message(FID, cmd(k), k * 0.05), k * 0.05 + 0.001) is not None
        missed = sorted(rng.uniform(10.0, 11.0) for _ in range(60))
        recorded = [tx.message(FID, cmd(1000 + i), t) for i, t in enumerate(missed)]
        events = [(t + 1.0, m) for t, m in zip(missed, recorded)]          # replayed 1 s late
        events += [(t, tx_msg) for t, tx_msg in ((11.0 + 0.05 * k, None) for k in range(1, 21))]
        taken = 0
        for t, msg in sorted(events, key=lambda e: e[0]):
            if msg is None:                                                 # ECU_2 goes on sending
                assert rx.receive(tx.message(FID, cmd(int(t * 1000)), t), t + 0.001) is not None
            elif rx.receive(msg, t) is not None:
                taken += 1
        return taken, rx.stats()

    taken, st = attack(timed())
    assert taken == 0 and st["replays"] == 60 and st["stale"] == 60 and st["auth_failures"] == 0
    taken_counter, _ = attack(protection())
    assert taken_counter > 0                          # what the counter scheme let through
    readme = " ".join((Path(__file__).resolve().parents[1] / "README.md").read_text(encoding="utf-8").split())
    assert (f"{taken} of {st['replays']} taken, where the counter scheme, `freshness = \"counter\"`, "
            f"takes {taken_counter})") in readme
    method = " ".join((Path(__file__).resolve().parents[1] / "docs" / "method.md").read_text(encoding="utf-8").split())
    assert f"stream: {taken} of {st['replays']}, the counter scheme {taken_counter})" in method


def test_a_frame_repeated_within_the_window_and_one_4096_ms_later_are_replays():
    prot = timed()
    tx, rx = prot.sender("ECU_2"), prot.receiver()
    msg = tx.message(FID, cmd(0), 1.0)
    assert rx.receive(msg, 1.001) is not None
    assert rx.receive(msg, 1.002) is None                        # the same value again
    assert rx.receive(tx.message(FID, cmd(1), 2.0), 2.001) is not None
    # the same low bits 4.096 s on: recognised in the wrap before, and too old
    assert rx.receive(msg, 1.001 + 4.096) is None
    st = rx.stats()
    assert st["replays"] == 2 and st["auth_failures"] == 0 and [a.kind for a in rx.alarms] == [REPLAY, REPLAY]


def test_a_sender_may_run_ahead_within_the_window_not_beyond_and_a_burst_in_one_tick_is_taken():
    prot = timed(freshness_window_s=0.05)
    tx, rx = prot.sender("ECU_2"), prot.receiver()
    burst = [tx.message(FID, cmd(k), 3.0) for k in range(40)]    # 40 frames in one tick: 2.5 ticks of values
    assert all(rx.receive(m, 3.0005) is not None for m in burst)
    ahead = tx.message(FID, cmd(50), 3.040)                      # the sender's clock 40 ms ahead
    assert rx.receive(ahead, 3.0006) is not None
    far = tx.message(FID, cmd(51), 3.200)                        # 200 ms ahead: not taken
    assert rx.receive(far, 3.0007) is None
    forged = bytearray(tx.message(FID, cmd(52), 3.3).data)
    forged[-1] ^= 1
    assert rx.accept(FID, bytes(forged), 3.3) is None
    st = rx.stats()
    assert st["accepted"] == 41 and st["auth_failures"] + st["replays"] == 2


@pytest.mark.parametrize("bad", [{"freshness": "clock"}, {"freshness_window_s": 0.0},
                                 {"freshness_window_s": 2.5}])
def test_bad_freshness_settings_are_refused(bad):
    with pytest.raises(ValueError, match="freshness"):
        timed(**bad)


def test_the_scenario_takes_the_freshness_settings_the_receiver_takes():
    """[security] freshness and freshness_window_s are checked where the scenario loads
    (it loads no CAN library, so with its own literals): the same bounds as the SecOC
    receiver's, held together here."""
    from fmu_setm.can_bus.secoc import FRESHNESS_SCHEMES, MAX_FRESHNESS_WINDOW_S
    from fmu_setm.errors import InputError
    from fmu_setm.scenario.model import SecuritySection
    for scheme in FRESHNESS_SCHEMES:
        SecuritySection(freshness=scheme).validate()
    SecuritySection(freshness_window_s=MAX_FRESHNESS_WINDOW_S - 0.001).validate()
    with pytest.raises(InputError):
        SecuritySection(freshness_window_s=MAX_FRESHNESS_WINDOW_S).validate()
