"""The CAN databases of the platoon, generated here and committed as fmu_setm.dbc and
fmu_setm_secoc.dbc.

The generator is the source of truth; the committed files are what external tools
(`cantools decode`, bus analysers) read. Regenerate both with ``python -m can_bus.dbc``.

fmu_setm.dbc is the bus of security modes none and e2e: classic CAN frames, every one
ending in a CRC-8 over its data id and payload, with a 4-bit alive counter.

fmu_setm_secoc.dbc is the bus of security mode secoc (AUTOSAR SecOC, can_bus.secoc):
the same ids and signals, but ActuatorCmd_n and VehicleState_n are CAN FD frames of 16
bytes sent with bit-rate switch:

    bytes 0..7    the authentic PDU: the E2E-protected frame of fmu_setm.dbc
                  (ActuatorCmd 6 bytes zero-padded to 8; VehicleState 8)
    bytes 8..9    FreshnessValue: the low 16 bits of the 64-bit freshness counter of
                  the frame id (big-endian, as cantools.autosar.secoc packs it)
    bytes 10..15  Authenticator: the AES-128-CMAC truncated to its first 48 bits, over
                  data id (16 bits: the frame id), the 8-byte authentic PDU and the full
                  64-bit freshness value

The rig's sensor and clock frames (PlantPosition_n, PlantVelocity_n, RigClock) travel
on the rig's own channel, the plant's own wiring; they stay classic and E2E-protected.
"""

from __future__ import annotations

import argparse
from collections import OrderedDict
from pathlib import Path

import cantools
from cantools.database.can import Message, Node, Signal
from cantools.database.can.formats.dbc import DbcAttribute, DbcAttributeDefinition, DbcSpecifics
from cantools.database.conversion import BaseConversion

DBC_PATH = Path(__file__).with_name("fmu_setm.dbc")
SECOC_DBC_PATH = Path(__file__).with_name("fmu_setm_secoc.dbc")

GATEWAY_NODE = "GW"
# Actuator ids sit below the state ids so a command wins arbitration over state traffic.
ACTUATOR_BASE_ID = 0x080
STATE_BASE_ID = 0x100
POSITION_BASE_ID = 0x180
VELOCITY_BASE_ID = 0x200
SENSOR_POS_SCALE_M = 0.0001
SENSOR_POSX_RANGE_M = (1 << 32) * SENSOR_POS_SCALE_M
SENSOR_VEL_SCALE_MPS = 0.00001
CLOCK_FRAME_ID = 0x7F0
CLOCK_NAME = "RigClock"
# Intrusion alarms of a split run (nodes.alarms): the rig's at 0x001, ECU_n's at 0x001 + n,
# below every other id so that an alarm wins arbitration over the traffic it is about.
ALARM_BASE_ID = 0x001
RIG_ALARM_NAME = "RigAlarm"
# the kinds an alarm frame carries, by their code in its Kind signal (nodes.ids.ALARM_KINDS)
ALARM_KIND_CODES = ("spoofing", "flooding", "replay", "auth_failure")
RIG_NODE = "RIG"
ACTUATOR_LENGTH_BYTES = 6
STATE_LENGTH_BYTES = 8
# Keeps every actuator id in 0x081..0x0FF, clear of the state ids.
MAX_VEHICLES_LIMIT = 0x7F
# The vehicles the committed DBC defines frames for (fmu_setm.scenario.model.MAX_VEHICLES).
DBC_VEHICLES = 64

# The secured (SecOC) layout, see the module docstring.
SECOC_FRAME_BYTES = 16
SECOC_PDU_BYTES = 8              # the authentic PDU, zero-padded to this length
SECOC_FRESHNESS_BITS = 64        # the full freshness value, per frame id
SECOC_FRESHNESS_TX_BITS = 16     # its low bits carried in the frame
SECOC_MAC_TX_BITS = 48           # the leading bits of the CMAC carried in the frame
SECOC_FRESHNESS_BYTE = SECOC_PDU_BYTES
SECOC_MAC_BYTE = SECOC_PDU_BYTES + SECOC_FRESHNESS_TX_BITS // 8

POSX_SCALE_M = 0.002
POSX_BITS = 20
# One full turn of the PosX counter; the sender transmits x modulo this.
POSX_RANGE_M = (1 << POSX_BITS) * POSX_SCALE_M


def ecu_node(vehicle: int) -> str:
    return f"ECU_{vehicle}"


def actuator_name(vehicle: int) -> str:
    return f"ActuatorCmd_{vehicle}"


def state_name(vehicle: int) -> str:
    return f"VehicleState_{vehicle}"


def actuator_frame_id(vehicle: int) -> int:
    return ACTUATOR_BASE_ID + vehicle


def position_name(vehicle: int) -> str:
    return f"PlantPosition_{vehicle}"


def position_frame_id(vehicle: int) -> int:
    return POSITION_BASE_ID + vehicle


def velocity_name(vehicle: int) -> str:
    return f"PlantVelocity_{vehicle}"


def velocity_frame_id(vehicle: int) -> int:
    return VELOCITY_BASE_ID + vehicle


def state_frame_id(vehicle: int) -> int:
    return STATE_BASE_ID + vehicle


def alarm_name(vehicle: int) -> str:
    """The alarm frame of ECU_vehicle; vehicle 0: the rig's."""
    return RIG_ALARM_NAME if vehicle == 0 else f"IdsAlarm_{vehicle}"


def alarm_frame_id(vehicle: int) -> int:
    """The id of ECU_vehicle's alarm frame; vehicle 0: the rig's."""
    return ALARM_BASE_ID + vehicle


def _signal(name, start, length, *, scale=1, offset=0, signed=False, minimum, maximum,
            unit=None, comment, receivers, byte_order="little_endian"):
    return Signal(
        name=name,
        start=start,
        length=length,
        byte_order=byte_order,
        is_signed=signed,
        conversion=BaseConversion.factory(scale=scale, offset=offset),
        minimum=minimum,
        maximum=maximum,
        unit=unit,
        comment=comment,
        receivers=list(receivers),
    )


def _counter_and_crc(counter_start: int, crc_start: int, receivers, frame: str):
    return [
        _signal("Counter", counter_start, 4, minimum=0, maximum=15, receivers=receivers,
                comment=f"Rolling 4-bit alive counter of {frame}; advances by 1 per frame "
                        "so receivers detect repeated, lost and stale frames."),
        _signal("CRC", crc_start, 8, minimum=0, maximum=255, receivers=receivers,
                comment="CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF) over the "
                        "frame id low byte, high byte, then all other payload bytes."),
    ]


def _actuator_message(vehicle: int) -> Message:
    receivers = [GATEWAY_NODE]
    signals = [
        _signal("ForceX", 0, 16, signed=True, minimum=-32768, maximum=32767, unit="N",
                receivers=receivers,
                comment="Longitudinal force demand on the vehicle body; the sender clamps "
                        "to the signal range."),
        _signal("ForceY", 16, 16, signed=True, minimum=-32768, maximum=32767, unit="N",
                receivers=receivers,
                comment="Lateral force demand on the vehicle body; the sender clamps to "
                        "the signal range."),
        # Bits 36..39 are spare and sent as zero; the CRC covers them.
        *_counter_and_crc(32, 40, receivers, actuator_name(vehicle)),
    ]
    return Message(
        frame_id=actuator_frame_id(vehicle),
        name=actuator_name(vehicle),
        length=ACTUATOR_LENGTH_BYTES,
        signals=signals,
        senders=[ecu_node(vehicle)],
        comment=f"Force command from the controller ECU of vehicle {vehicle} to the "
                "actuator gateway. Bits 36..39 are spare (zero).",
    )


def _state_message(vehicle: int, max_vehicles: int) -> Message:
    receivers = [ecu_node(m) for m in range(1, max_vehicles + 1) if m != vehicle]
    posx_max_m = round(((1 << POSX_BITS) - 1) * POSX_SCALE_M, 3)
    signals = [
        _signal("PosX", 0, POSX_BITS, scale=POSX_SCALE_M, minimum=0, maximum=posx_max_m,
                unit="m", receivers=receivers,
                comment=f"Longitudinal position modulo {POSX_RANGE_M:.3f} m; a receiver "
                        "unwraps it to the value nearest its own position."),
        _signal("PosY", 20, 12, scale=0.01, offset=-10, minimum=-10, maximum=30.95,
                unit="m", receivers=receivers,
                comment="Lateral position; the sender clamps to the signal range."),
        _signal("VelX", 32, 11, scale=0.02, offset=-5, minimum=-5, maximum=35.94,
                unit="m/s", receivers=receivers,
                comment="Longitudinal velocity; the sender clamps to the signal range."),
        _signal("VelY", 43, 9, scale=0.01, offset=-2.56, minimum=-2.56, maximum=2.55,
                unit="m/s", receivers=receivers,
                comment="Lateral velocity; the sender clamps to the signal range."),
        *_counter_and_crc(52, 56, receivers, state_name(vehicle)),
    ]
    return Message(
        frame_id=state_frame_id(vehicle),
        name=state_name(vehicle),
        length=STATE_LENGTH_BYTES,
        signals=signals,
        senders=[ecu_node(vehicle)],
        comment=f"Kinematic state of vehicle {vehicle}, broadcast by its ECU to the "
                "other ECUs of the platoon.",
    )


def _position_message(vehicle: int) -> Message:
    receivers = [ecu_node(vehicle)]
    signals = [
        _signal("PosX", 0, 32, scale=SENSOR_POS_SCALE_M, minimum=0, maximum=round(0xFFFFFFFF * SENSOR_POS_SCALE_M, 4),
                unit="m", receivers=receivers,
                comment=f"Longitudinal position modulo {SENSOR_POSX_RANGE_M:.4f} m, 0.1 mm steps."),
        _signal("PosY", 32, 20, scale=SENSOR_POS_SCALE_M, signed=True, minimum=-52.4288, maximum=52.4287,
                unit="m", receivers=receivers, comment="Lateral position, 0.1 mm steps."),
        *_counter_and_crc(52, 56, receivers, position_name(vehicle)),
    ]
    return Message(frame_id=position_frame_id(vehicle), name=position_name(vehicle), length=8,
                   signals=signals, senders=[RIG_NODE],
                   comment=f"Position sensor of vehicle {vehicle}'s plant, from the HIL rig to that "
                           "vehicle's ECU every step (the rig's own channel in a split run). Sensors are "
                           "finer than the state broadcast: they stand for the vehicle's own wiring.")


def _velocity_message(vehicle: int) -> Message:
    receivers = [ecu_node(vehicle)]
    signals = [
        _signal("VelX", 0, 24, scale=SENSOR_VEL_SCALE_MPS, signed=True, minimum=-83.88608, maximum=83.88607,
                unit="m/s", receivers=receivers, comment="Longitudinal velocity, 0.01 mm/s steps."),
        _signal("VelY", 24, 24, scale=SENSOR_VEL_SCALE_MPS, signed=True, minimum=-83.88608, maximum=83.88607,
                unit="m/s", receivers=receivers, comment="Lateral velocity, 0.01 mm/s steps."),
        *_counter_and_crc(48, 56, receivers, velocity_name(vehicle)),
    ]
    return Message(frame_id=velocity_frame_id(vehicle), name=velocity_name(vehicle), length=8,
                   signals=signals, senders=[RIG_NODE],
                   comment=f"Velocity sensor of vehicle {vehicle}'s plant, sent right after its position.")


def _clock_message(max_vehicles: int) -> Message:
    receivers = [ecu_node(m) for m in range(1, max_vehicles + 1)]
    signals = [
        _signal("Step", 0, 32, minimum=0, maximum=0xFFFFFFFF, receivers=receivers,
                comment="Index of the rig's simulation step whose sensor frames follow."),
        _signal("Running", 32, 1, minimum=0, maximum=1, receivers=receivers,
                comment="1 while the run goes on; 0 in the last frame of a run."),
        *_counter_and_crc(36, 56, receivers, CLOCK_NAME),
    ]
    return Message(frame_id=CLOCK_FRAME_ID, name=CLOCK_NAME, length=8, signals=signals,
                   senders=[RIG_NODE],
                   comment="Simulation clock of the HIL rig, once per step before the sensor frames.")


def _alarm_message(vehicle: int, max_vehicles: int) -> Message:
    sender = RIG_NODE if vehicle == 0 else ecu_node(vehicle)
    receivers = [GATEWAY_NODE, RIG_NODE] + [ecu_node(m) for m in range(1, max_vehicles + 1) if m != vehicle]
    receivers = [r for r in receivers if r != sender]
    kinds = ", ".join(f"{code} {kind}" for code, kind in enumerate(ALARM_KIND_CODES))
    signals = [
        _signal("Kind", 0, 3, minimum=0, maximum=len(ALARM_KIND_CODES) - 1, receivers=receivers,
                comment=f"What the sender detected: {kinds}."),
        _signal("Cleared", 3, 1, minimum=0, maximum=1, receivers=receivers,
                comment="0 when the episode starts (the first evidence), 1 when it has ended "
                        "(no evidence for the detector's clear-after time)."),
        _signal("Extended", 4, 1, minimum=0, maximum=1, receivers=receivers,
                comment="1 when AlarmId is a 29-bit id."),
        _signal("AlarmId", 8, 29, minimum=0, maximum=(1 << 29) - 1, receivers=receivers,
                comment="The frame id the alarm is about (spoofed, flooding, replayed or failing "
                        "authentication)."),
        # bits 5..7, 37..39 and 44..55 are spare and sent as zero; the CRC covers them
        *_counter_and_crc(40, 56, receivers, alarm_name(vehicle)),
    ]
    who = "the HIL rig (flooding it saw on the formation bus)" if vehicle == 0 else \
        f"the controller ECU of vehicle {vehicle} (spoofing of its own ids, replays and " \
        "authentication failures its receiver saw)"
    return Message(frame_id=alarm_frame_id(vehicle), name=alarm_name(vehicle), length=8, signals=signals,
                   senders=[sender],
                   comment=f"Intrusion alarm of {who}, sent at the start and at the end of an episode "
                           "in a split run, where no other node can see it: the gateway and the "
                           "neighbours act on it.")


def build_database(max_vehicles: int = DBC_VEHICLES) -> cantools.database.Database:
    """The platoon's CAN database: one ActuatorCmd_n and one VehicleState_n per vehicle,
    for a split (HIL) run the rig's PlantPosition_n, PlantVelocity_n and RigClock, and the
    alarm frames of the rig (RigAlarm) and of every ECU (IdsAlarm_n)."""
    if not 1 <= max_vehicles <= MAX_VEHICLES_LIMIT:
        raise ValueError(f"max_vehicles must be in 1..{MAX_VEHICLES_LIMIT}, got {max_vehicles}")
    nodes = [Node(GATEWAY_NODE, comment="Actuator gateway: applies the force commands "
                                        "of every vehicle to the plant.")]
    nodes += [Node(ecu_node(n), comment=f"Controller ECU of vehicle {n}.")
              for n in range(1, max_vehicles + 1)]
    nodes.append(Node(RIG_NODE, comment="HIL rig: steps the plant FMUs, sends their sensors "
                                        "and the simulation clock."))
    messages = [_clock_message(max_vehicles), _alarm_message(0, max_vehicles)]
    for n in range(1, max_vehicles + 1):
        messages.append(_alarm_message(n, max_vehicles))
        messages.append(_actuator_message(n))
        messages.append(_state_message(n, max_vehicles))
        messages.append(_position_message(n))
        messages.append(_velocity_message(n))
    messages.sort(key=lambda m: m.frame_id)
    return cantools.database.Database(messages=messages, nodes=nodes, version="")


def dbc_text(max_vehicles: int = DBC_VEHICLES) -> str:
    return build_database(max_vehicles).as_dbc_string()


def is_secured_name(name: str) -> bool:
    """True for the messages mode secoc carries as secured CAN FD frames: what an ECU
    sends, and the rig's alarm (an alarm anyone could forge would let anyone make every
    ECU distrust its neighbours); the rig's sensor and clock frames stay classic, E2E
    checked (the sensor bus is the rig's own wiring)."""
    return name.startswith(("ActuatorCmd_", "VehicleState_", "IdsAlarm_")) or name == RIG_ALARM_NAME


def _secured(message: Message) -> Message:
    """message in the secured layout: its signals where they were, then the truncated
    freshness value and MAC, in a 16-byte CAN FD frame."""
    receivers = sorted({r for sig in message.signals for r in sig.receivers})
    # bitstruct (cantools.autosar.secoc) packs both fields most significant bit first:
    # big-endian signals, whose DBC start bit is the msb (bit 7 of their first byte)
    signals = [*message.signals,
               _signal("FreshnessValue", 8 * SECOC_FRESHNESS_BYTE + 7, SECOC_FRESHNESS_TX_BITS,
                       minimum=0, maximum=(1 << SECOC_FRESHNESS_TX_BITS) - 1, receivers=receivers,
                       byte_order="big_endian",
                       comment=f"SecOC: the low {SECOC_FRESHNESS_TX_BITS} bits of the "
                               f"{SECOC_FRESHNESS_BITS}-bit freshness counter of this frame id; "
                               "the receiver rebuilds the full value."),
               _signal("Authenticator", 8 * SECOC_MAC_BYTE + 7, SECOC_MAC_TX_BITS,
                       minimum=0, maximum=(1 << SECOC_MAC_TX_BITS) - 1, receivers=receivers,
                       byte_order="big_endian",
                       comment=f"SecOC: the first {SECOC_MAC_TX_BITS} bits of the AES-128-CMAC "
                               "(key of the sending node) over the data id (the frame id, 16 bits), "
                               f"bytes 0..{SECOC_PDU_BYTES - 1} and the full freshness value.")]
    return Message(
        frame_id=message.frame_id,
        name=message.name,
        length=SECOC_FRAME_BYTES,
        signals=signals,
        senders=list(message.senders),
        is_fd=True,
        comment=f"{message.comment} Secured (AUTOSAR SecOC): CAN FD with bit-rate switch, "
                f"bytes 0..{SECOC_PDU_BYTES - 1} the authentic PDU (zero-padded), "
                f"{SECOC_FRESHNESS_BYTE}..{SECOC_MAC_BYTE - 1} FreshnessValue, "
                f"{SECOC_MAC_BYTE}..{SECOC_FRAME_BYTES - 1} Authenticator.",
    )


def build_secoc_database(max_vehicles: int = DBC_VEHICLES) -> cantools.database.Database:
    """The database of security mode secoc: build_database's, with ActuatorCmd_n and
    VehicleState_n in the secured CAN FD layout (module docstring); a CAN FD bus, so the
    DBC carries VFrameFormat StandardCAN_FD for them and CANFD_BRS."""
    plain = build_database(max_vehicles)
    messages = [_secured(m) if is_secured_name(m.name) else m for m in plain.messages]
    bus_type = DbcAttributeDefinition(name="BusType", default_value="CAN", kind=None,
                                      type_name="STRING")
    dbc = DbcSpecifics(attributes=OrderedDict(BusType=DbcAttribute("CAN FD", bus_type)),
                       attribute_definitions=OrderedDict(BusType=bus_type))
    return cantools.database.Database(messages=messages, nodes=list(plain.nodes), version="",
                                      dbc_specifics=dbc)


def secoc_dbc_text(max_vehicles: int = DBC_VEHICLES) -> str:
    return build_secoc_database(max_vehicles).as_dbc_string()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description="Write the platoon's CAN databases "
                                                 "(fmu_setm.dbc and fmu_setm_secoc.dbc).")
    parser.add_argument("--max-vehicles", type=int, default=DBC_VEHICLES)
    parser.add_argument("-o", "--output", type=Path, default=DBC_PATH)
    parser.add_argument("--secoc-output", type=Path, default=SECOC_DBC_PATH)
    args = parser.parse_args(argv)
    # newline="" keeps the files byte-identical to the generator on every platform.
    args.output.write_text(dbc_text(args.max_vehicles), encoding="utf-8", newline="")
    print(f"wrote {args.output}")
    args.secoc_output.write_text(secoc_dbc_text(args.max_vehicles), encoding="utf-8", newline="")
    print(f"wrote {args.secoc_output}")


if __name__ == "__main__":
    main()
