import itertools

import pytest

from fmu_setm.can_bus import make_message, open_bus, parse_bus_spec, resolve_bus_config
from fmu_setm.can_bus.bus import DEFAULT_CHANNEL

_channels = itertools.count()


@pytest.fixture
def no_can_config(monkeypatch, tmp_path):
    """python-can's configuration sources emptied: no CAN_* env, no ~/.canrc."""
    import can.util
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can, "rc", {})
    if can.util.load_file_config():
        pytest.skip("a system-wide python-can config file is present")
    return tmp_path


def test_fallback_is_virtual_fmu_setm(no_can_config):
    config = resolve_bus_config()
    assert config["interface"] == "virtual"
    assert config["channel"] == DEFAULT_CHANNEL
    assert config["preserve_timestamps"] is True
    assert config["receive_own_messages"] is False
    with open_bus() as bus:
        assert bus.channel_info.endswith(DEFAULT_CHANNEL)
        assert bus.preserve_timestamps and not bus.receive_own_messages


def test_environment_is_honoured(no_can_config, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "from-env")
    assert resolve_bus_config()["channel"] == "from-env"
    monkeypatch.delenv("CAN_INTERFACE")
    monkeypatch.delenv("CAN_CHANNEL")
    monkeypatch.setenv("CAN_CONFIG", '{"interface": "virtual", "channel": "from-json"}')
    assert resolve_bus_config()["channel"] == "from-json"


def test_canrc_is_honoured(no_can_config):
    (no_can_config / ".canrc").write_text("[default]\ninterface = virtual\nchannel = rc\n")
    assert resolve_bus_config()["channel"] == "rc"


def test_explicit_arguments_win(no_can_config, monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "vcan0")
    config = resolve_bus_config("virtual", "mine")
    assert (config["interface"], config["channel"]) == ("virtual", "mine")
    assert resolve_bus_config()["interface"] == "socketcan"


def test_virtual_pair_preserves_sender_timestamps():
    channel = f"test-bus-{next(_channels)}"
    with open_bus("virtual", channel) as a, open_bus("virtual", channel) as b:
        a.send(make_message(0x101, b"\x01\x02", 12.345))
        got = b.recv(timeout=1.0)
        assert got.timestamp == 12.345
        assert a.recv(timeout=0.0) is None  # no own messages


def test_make_message():
    msg = make_message(0x7FF, b"\x01\x02\x03", 0.5)
    assert (msg.arbitration_id, msg.is_extended_id, msg.dlc, msg.timestamp) == (
        0x7FF, False, 3, 0.5)
    with pytest.raises(ValueError):
        make_message(0x800, b"", 0.0)


def test_parse_bus_spec():
    assert parse_bus_spec("socketcan:vcan0") == ("socketcan", "vcan0")
    assert parse_bus_spec(" virtual:fmu-setm ") == ("virtual", "fmu-setm")


@pytest.mark.parametrize("spec", ["", "socketcan", "socketcan:", ":vcan0", ":", None,
                                  "nosuchinterface:can0"])
def test_parse_bus_spec_errors(spec):
    with pytest.raises(ValueError, match="INTERFACE:CHANNEL"):
        parse_bus_spec(spec)
