"""Issue 24, item 12: python-can's virtual bus, whose filters are tested in Python, gave a
worse formation than simbus (paper-published: 179,096 frames and a 7.6 m final error
against 3,968 and 0.027 m). BusABC.recv(0) answers None at the first queued frame its
filters reject, so an ECU draining its bus each step read neighbours' frames later and
later. open_bus wraps such an interface (PollFilteredBus); simbus and the kernel's
interfaces filter at delivery and are left as they are."""

import dataclasses
import itertools

import can
import pytest

from fmu_setm.can_bus.bus import PollFilteredBus, filters_in_python, open_bus
from fmu_setm.can_bus.interfaces.simbus import SimBus

_names = (f"poll-filtered-{i}" for i in itertools.count())


def _drain(bus):
    out = []
    while (msg := bus.recv(0.0)) is not None:
        out.append(msg.arbitration_id)
    return out


@pytest.fixture
def channel():
    return next(_names)


def test_a_filtered_virtual_node_drains_every_frame_that_passes(channel):
    with open_bus("virtual", channel) as tx, \
            open_bus("virtual", channel, can_filters=[{"can_id": 0x101, "can_mask": 0x7FF}]) as rx:
        assert isinstance(rx, PollFilteredBus)
        for fid in (0x200, 0x101, 0x201, 0x202, 0x101, 0x203):
            tx.send(can.Message(arbitration_id=fid, data=b"\x01", is_extended_id=False))
        assert _drain(rx) == [0x101, 0x101]   # both, in one poll; the four others are gone
        assert _drain(rx) == []


def test_a_filtered_virtual_node_waits_out_its_timeout_and_skips_what_its_filters_reject(channel):
    with open_bus("virtual", channel) as tx, \
            open_bus("virtual", channel, can_filters=[{"can_id": 0x101, "can_mask": 0x7FF}]) as rx:
        assert rx.recv(0.02) is None
        tx.send(can.Message(arbitration_id=0x300, is_extended_id=False))
        tx.send(can.Message(arbitration_id=0x101, data=b"\x07", is_extended_id=False))
        msg = rx.recv(1.0)
        assert msg is not None and msg.arbitration_id == 0x101 and msg.data == b"\x07"
        assert rx.recv(0.0) is None


def test_a_node_without_filters_and_a_bus_that_filters_at_delivery_are_not_wrapped(channel):
    with open_bus("virtual", channel) as plain:
        assert not isinstance(plain, PollFilteredBus)
    assert filters_in_python(can.Bus(interface="virtual", channel=channel))
    assert SimBus._apply_filters is not can.BusABC._apply_filters   # simbus filters at delivery
    with open_bus("simbus", channel, can_filters=[{"can_id": 0x101, "can_mask": 0x7FF}], node_name="n") as sim:
        assert not isinstance(sim, PollFilteredBus) and not filters_in_python(sim)


def test_the_wrapper_shuts_its_bus_down_and_passes_on_what_only_the_interface_has(channel):
    rx = open_bus("virtual", channel, can_filters=[{"can_id": 0x101, "can_mask": 0x7FF}])
    assert rx.receive_own_messages is False          # the virtual bus's own attribute
    inner = rx._bus
    rx.shutdown()
    assert inner._is_shutdown


def test_on_the_virtual_bus_every_ecu_reads_its_neighbours_state_frames_the_step_after_they_were_sent(
        tmp_path, monkeypatch):
    """The published rule's traffic (every command also on the others' queues) on python-can's
    virtual bus: the lag between a state frame's stamp and the step its receiver reads it
    stays one step; it was 0.5 to 1 s after 4 s, with neighbours taken for silent."""
    import fmu_setm
    from fmu_setm.nodes import ecu as ecu_mod
    from fmu_setm.scenario import load_scenario
    lags = []
    original = ecu_mod.Ecu.receive

    def receive(self, t_s, own_x_m):
        recv = self.bus.recv

        def spy(timeout=None):
            msg = recv(timeout)
            if msg is not None and msg.arbitration_id in self._state_ids:
                lags.append(t_s - msg.timestamp)
            return msg
        self.bus.recv = spy
        try:
            original(self, t_s, own_x_m)
        finally:
            del self.bus.recv

    monkeypatch.setattr(ecu_mod.Ecu, "receive", receive)
    sc = dataclasses.replace(load_scenario("paper-published"), duration_s=2.0)
    s = fmu_setm.run(sc, tmp_path / "virtual", bus=f"virtual:{next(_names)}", figures=False)
    assert len(lags) > 500
    assert max(lags) <= sc.step_s + 1e-9, max(lags)
    assert s["bus"]["neighbour_silences"] == []


def test_the_run_table_says_what_the_bus_load_means_on_a_bus_without_a_bit_rate(tmp_path):
    """simbus runs at [bus].bitrate_bps; on python-can's virtual bus that rate is only what the
    load is computed at, and the table says so (whatever the line wrapping)."""
    import subprocess
    import sys
    toml = tmp_path / "short.toml"
    from fmu_setm.scenario import builtin_path
    toml.write_text(builtin_path("paper").read_text().replace("duration_s = 50.0", "duration_s = 0.2"))
    said = {}
    for bus in ("simbus", "virtual"):
        proc = subprocess.run([sys.executable, "-m", "fmu_setm", "run", str(toml), "--bus", f"{bus}:{next(_names)}",
                               "--no-figures", "--out", str(tmp_path / bus)], capture_output=True, text=True,
                              timeout=300)
        assert proc.returncode == 0, proc.stderr
        said[bus] = " ".join(proc.stdout.split())
    note = "bus load at 500 kbit/s (what these frames would take at it: this bus has no bit rate)"
    assert note in said["virtual"]
    assert "bus load at 500 kbit/s" in said["simbus"] and "this bus has no bit rate" not in said["simbus"]


def test_the_paper_on_virtual_and_on_simbus_differs_frame_by_frame_not_in_kind(tmp_path, fmu_dir):
    """README "The bus": on python-can's virtual bus (commands applied in the step they are
    sent, no frame time) the paper's scenario settles as on simbus to within 5 ms, and its
    formation error 5 s in differs by less than 3 cm."""
    import fmu_setm
    from fmu_setm.scenario import load_scenario
    sc = dataclasses.replace(load_scenario("paper"), duration_s=5.0)
    s = {bus: fmu_setm.run(sc, tmp_path / bus, bus=f"{bus}:{next(_names)}", figures=False, fmu_dir=fmu_dir)
         for bus in ("simbus", "virtual")}
    settle = {bus: [v["settling_time_s"] for v in r["vehicles"]] for bus, r in s.items()}
    assert all(a is not None and b is not None and abs(a - b) <= 0.005
               for a, b in zip(settle["simbus"], settle["virtual"])), settle
    err = [r["formation"]["error_at_5s_m"] for r in s.values()]
    assert abs(err[0] - err[1]) < 0.03, err
    assert s["simbus"]["bus"]["frames"] != s["virtual"]["bus"]["frames"] or \
        [v["control_updates"] for v in s["simbus"]["vehicles"]] != [v["control_updates"] for v in s["virtual"]["vehicles"]]
