"""Bus access the python-can way: configuration from CAN_INTERFACE / CAN_CHANNEL /
CAN_BITRATE / CAN_CONFIG and ~/.canrc, with an in-process virtual bus as the fallback."""

from __future__ import annotations

import time
from typing import Any

import can
import can.util

DEFAULT_INTERFACE = "virtual"
DEFAULT_CHANNEL = "fmu-setm"
BUS_SPEC_FORM = "INTERFACE:CHANNEL"
# interfaces that live in one process, whose frames carry the time their sender stamped
# (simulation time); every other bus stamps frames with the kernel's clock
SIMULATED_INTERFACES = ("simbus", "virtual")


def interface_configured(given: dict | None = None, context: str | None = None) -> bool:
    """True when an argument, the environment or a python-can config file names an
    interface (so the caller's own fallback does not apply)."""
    return _interface_configured(dict(given or {}), context)


def _interface_configured(given: dict, context: str | None) -> bool:
    # load_config has no lowest-priority default: an interface left unset anywhere is an
    # error there, so look at the same sources first to know when the fallback applies.
    sources = [given, can.rc, can.util.load_environment_config(),
               can.util.load_file_config()]
    if context:
        sources += [can.util.load_environment_config(context),
                    can.util.load_file_config(section=context)]
    return any(src.get("interface") or src.get("bustype") for src in sources)


def resolve_bus_config(interface: str | None = None, channel: Any = None,
                       config_context: str | None = None, **kwargs: Any) -> dict:
    """The keyword arguments open_bus hands to can.Bus, after python-can's configuration
    lookup; explicit arguments win over the environment and config files."""
    given = dict(kwargs)
    if interface is not None:
        given["interface"] = interface
    if channel is not None:
        given["channel"] = channel
    if not _interface_configured(given, config_context):
        given["interface"] = DEFAULT_INTERFACE
    config = dict(can.util.load_config(config=given, context=config_context))
    if config["interface"] == "virtual":
        if config.get("channel") is None:
            config["channel"] = DEFAULT_CHANNEL
        # Frames on a simulated bus carry simulation time, set by the sender.
        config.setdefault("preserve_timestamps", True)
        config.setdefault("receive_own_messages", False)
    return config


def open_bus(interface: str | None = None, channel: Any = None, **kwargs: Any) -> can.BusABC:
    """A python-can bus; with nothing given, whatever python-can's configuration names,
    else a virtual bus on channel 'fmu-setm'. Call shutdown() (or use `with`) when done.
    With can_filters on an interface that filters in Python (python-can's virtual among
    them) the bus is a PollFilteredBus, so that recv(0) drains every frame that passes."""
    config = resolve_bus_config(interface, channel, **kwargs)
    filters = config.pop("can_filters", None)
    # The configuration is already resolved; a second lookup could only re-add values.
    bus = can.Bus(ignore_config=True, **config)
    if not filters:
        return bus
    if filters_in_python(bus):
        return PollFilteredBus(bus, filters)
    bus.set_filters(filters)
    return bus


def filters_in_python(bus: can.BusABC) -> bool:
    """True when bus leaves its acceptance filters to BusABC, which tests them in recv()
    (its interface does not apply them in the kernel, the hardware or at delivery)."""
    return type(bus)._apply_filters is can.BusABC._apply_filters


class PollFilteredBus(can.BusABC):
    """A bus whose filters are tested here, over every frame already received.

    BusABC.recv(0) answers None at the first queued frame its filters reject, with frames
    that pass still queued behind it (python-can pull request 1686). A node that drains
    its bus each step with recv(0) until None then reads a frame one step late for every
    rejected frame ahead of it, and the backlog grows with the traffic: on python-can's
    virtual bus the paper's published rule lost its formation (frames read up to 1 s after
    they were sent, neighbours taken for silent). The wrapped bus carries no filters, so
    its None means nothing is left."""

    def __init__(self, bus: can.BusABC, can_filters) -> None:
        self._bus = bus
        super().__init__(channel=getattr(bus, "channel", None), can_filters=can_filters)
        self.channel_info = f"{bus.channel_info} (filters tested over every queued frame)"

    def _recv_internal(self, timeout: float | None):
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else max(deadline - time.monotonic(), 0.0)
            msg = self._bus.recv(left)
            if msg is None:
                return None, True
            if self._matches_filters(msg):
                return msg, True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._bus.send(msg, timeout)

    @property
    def protocol(self):
        return self._bus.protocol

    @property
    def state(self):
        return self._bus.state

    def flush_tx_buffer(self) -> None:
        self._bus.flush_tx_buffer()

    def shutdown(self) -> None:
        try:
            self._bus.shutdown()
        finally:
            super().shutdown()

    def __getattr__(self, name: str):
        # what only the wrapped interface has (a virtual bus's receive_own_messages, ...)
        bus = self.__dict__.get("_bus")
        if bus is None:
            raise AttributeError(name)
        return getattr(bus, name)


def parse_bus_spec(spec: str) -> tuple[str, str]:
    """'socketcan:vcan0' -> ('socketcan', 'vcan0')."""
    if not isinstance(spec, str):
        raise ValueError(f"bus spec must be a string of the form '{BUS_SPEC_FORM}', "
                         f"got {spec!r}")
    interface, sep, channel = spec.strip().partition(":")
    interface, channel = interface.strip(), channel.strip()
    if not sep or not interface or not channel:
        raise ValueError(f"bad bus spec {spec!r}: expected '{BUS_SPEC_FORM}', "
                         "e.g. 'socketcan:vcan0' or 'virtual:fmu-setm'")
    if interface not in can.util.VALID_INTERFACES:
        raise ValueError(f"bad bus spec {spec!r}: unknown interface {interface!r} in "
                         f"'{BUS_SPEC_FORM}'; python-can knows "
                         f"{', '.join(sorted(can.util.VALID_INTERFACES))}")
    return interface, channel


def make_message(frame_id: int, data: bytes, timestamp_s: float) -> can.Message:
    """A classic CAN data frame with an 11-bit id, stamped with timestamp_s."""
    if not 0 <= frame_id <= 0x7FF:
        raise ValueError(f"frame id {frame_id:#x} does not fit 11 bits")
    return can.Message(arbitration_id=frame_id, data=data, timestamp=timestamp_s,
                       is_extended_id=False)
