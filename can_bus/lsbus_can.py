"""The CAN operations of FMI-LS-BUS 1.0 (FMI Layered Standard for Network
Communication), encoded and decoded.

Under FMI-LS-BUS an FMI 3.0 Binary variable (Tx_Data / Rx_Data) carries a buffer of
zero or more operations back to back, little-endian and packed:

    opCode u32 | length u32 (the whole operation, these 8 bytes included) | arguments

The layouts are those of the standard's headers fmi3LsBus.h, fmi3LsBusCan.h and
fmi3LsBusUtilCan.h (modelica/fmi-ls-bus, headers/). Operations carry no timestamp: an
operation happens at the time of the clock tick that delivers the buffer, so a caller
keeps the time next to the buffer, not inside it.

decode() never raises: it returns the operations it could read and a short text per
fault, each naming the byte offset of the operation it concerns. Where the fault is in
an operation's arguments its length field still frames the buffer, so that operation
is dropped and decoding goes on after it; where the length field itself is unusable
(shorter than the 8-byte header, or running past the end of the buffer) nothing after
it can be located and decoding stops. An operation of an unknown opCode is framed by
its length, so decoding goes on after it; it is listed in Decoded.skipped, not among
the faults, because what to do with it is the receiver's: FMI-LS-BUS counts it as a
corrupt operation (4____network_abstraction.adoc, Format Error), and the package's
nodes and bus simulation answer it, and every fault, with a Format Error carrying its
bytes.

Decoding accepts exactly the buffers encode() writes, field for field: decoding and
re-encoding a buffer without faults or skipped operations gives back its bytes.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Iterable, Union

MIME_TYPE = 'application/org.fmi-standard.fmi-ls-bus.can; version="1.0.0"'

# operation codes (fmi3LsBus.h for Format Error, fmi3LsBusCan.h for the rest)
OP_FORMAT_ERROR = 0x01
OP_CAN_TRANSMIT = 0x10
OP_CANFD_TRANSMIT = 0x11
OP_CANXL_TRANSMIT = 0x12
OP_CONFIRM = 0x20
OP_ARBITRATION_LOST = 0x30
OP_BUS_ERROR = 0x31
OP_CONFIGURATION = 0x40
OP_STATUS = 0x41
OP_WAKEUP = 0x42

# Bus Error errorCode
ERROR_BIT = 0x1
ERROR_BIT_STUFFING = 0x2
ERROR_FORM = 0x3
ERROR_CRC = 0x4
ERROR_ACK = 0x5
ERROR_BROKEN_ERROR_FRAME = 0x6
# Bus Error errorFlag
ERROR_FLAG_PRIMARY = 0x1
ERROR_FLAG_SECONDARY = 0x2
# Status status
STATUS_ERROR_ACTIVE = 0x1
STATUS_ERROR_PASSIVE = 0x2
STATUS_BUS_OFF = 0x3
# Configuration parameterType
CONFIG_CAN_BAUDRATE = 0x1
CONFIG_CANFD_BAUDRATE = 0x2
CONFIG_CANXL_BAUDRATE = 0x3
CONFIG_ARBITRATION_LOST_BEHAVIOR = 0x4
# Configuration arbitrationLostBehavior
ARBITRATION_LOST_BUFFER_AND_RETRANSMIT = 0x1
ARBITRATION_LOST_DISCARD_AND_NOTIFY = 0x2

STANDARD_ID_MAX = 0x7FF
EXTENDED_ID_MAX = 0x1FFFFFFF
CAN_MAX_DATA_BYTES = 8
CANFD_MAX_DATA_BYTES = 64
CANXL_MAX_DATA_BYTES = 2048
# A CAN FD frame's 4-bit DLC can only say these lengths; any other one a bus
# simulation would have to pad or refuse.
CANFD_DATA_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))

_HEADER = struct.Struct("<II")
_CAN = struct.Struct("<IBBH")           # id, ide, rtr, dataLength
_CANFD = struct.Struct("<IBBBH")        # id, ide, brs, esi, dataLength
_CANXL = struct.Struct("<IBBBBIH")      # id, ide, sec, sdt, vcid, af, dataLength
_ID = struct.Struct("<I")               # Confirm, Arbitration Lost
_BUS_ERROR = struct.Struct("<IBBB")     # id, errorCode, errorFlag, isSender
_U8 = struct.Struct("<B")               # Status; Configuration's parameterType
_BAUD = struct.Struct("<BI")            # parameterType, baudrate
_BEHAVIOR = struct.Struct("<BB")        # parameterType, arbitrationLostBehavior
_DATA_LENGTH = struct.Struct("<H")      # Format Error
HEADER_BYTES = _HEADER.size

_U8_MAX = 0xFF
_U32_MAX = 0xFFFFFFFF
_BAUD_KINDS = {CONFIG_CAN_BAUDRATE: "CAN", CONFIG_CANFD_BAUDRATE: "CAN FD", CONFIG_CANXL_BAUDRATE: "CAN XL"}


@dataclass(frozen=True)
class CanTransmit:
    """A classic CAN frame (0x10). A remote frame (rtr) carries no data bytes."""
    id: int
    ide: bool
    rtr: bool
    data: bytes


@dataclass(frozen=True)
class CanFdTransmit:
    """A CAN FD frame (0x11): brs, bit rate switch; esi, error state indicator."""
    id: int
    ide: bool
    brs: bool
    esi: bool
    data: bytes


@dataclass(frozen=True)
class CanXlTransmit:
    """A CAN XL frame (0x12): sec, simple extended content; sdt, SDU type; vcid,
    virtual CAN network id; af, acceptance field."""
    id: int
    ide: bool
    sec: bool
    sdt: int
    vcid: int
    af: int
    data: bytes


@dataclass(frozen=True)
class Confirm:
    """The frame `id` was acknowledged on the bus (0x20)."""
    id: int


@dataclass(frozen=True)
class ArbitrationLost:
    """The frame `id` lost arbitration and was discarded (0x30)."""
    id: int


@dataclass(frozen=True)
class BusError:
    """A bus error while `id` was on the bus (0x31): error_code ERROR_*, error_flag
    ERROR_FLAG_*, is_sender whether this FMU was transmitting it."""
    id: int
    error_code: int
    error_flag: int
    is_sender: bool


@dataclass(frozen=True)
class BaudRateConfiguration:
    """Configuration (0x40) of a baud rate: parameter_type CONFIG_CAN_BAUDRATE,
    CONFIG_CANFD_BAUDRATE or CONFIG_CANXL_BAUDRATE, the rate in bit/s."""
    parameter_type: int
    baud_rate_bps: int


@dataclass(frozen=True)
class ArbitrationLostConfiguration:
    """Configuration (0x40) of what the bus simulation does with a frame that lost
    arbitration: behavior ARBITRATION_LOST_*."""
    behavior: int


@dataclass(frozen=True)
class Status:
    """The CAN node state of the sending FMU (0x41): STATUS_*."""
    status: int


@dataclass(frozen=True)
class Wakeup:
    """A bus wake-up (0x42)."""


@dataclass(frozen=True)
class FormatError:
    """The bus-independent Format Error (0x01): the receiver could not read an
    operation; data holds (part of) the offending bytes."""
    data: bytes


Operation = Union[CanTransmit, CanFdTransmit, CanXlTransmit, Confirm, ArbitrationLost, BusError,
                  BaudRateConfiguration, ArbitrationLostConfiguration, Status, Wakeup, FormatError]


@dataclass(frozen=True)
class Decoded:
    """What decode() read: the operations in buffer order, one text per fault
    ("offset N: ...") and the (offset, opCode) of each unknown operation skipped."""
    operations: tuple = ()
    errors: tuple = ()
    skipped: tuple = ()


class MalformedBuffer(ValueError):
    """A buffer decode_strict() refused; `errors` holds every fault, the message the first."""

    def __init__(self, errors: tuple):
        super().__init__(errors[0])
        self.errors = errors


# ---------------------------------------------------------------------------- encoding

def _check_uint(name: str, value, maximum: int, minimum: int = 0) -> int:
    # bool is an int: a flag passed where a number belongs is a caller's slip
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an integer in {minimum}..{maximum}, got {value!r}")
    if not minimum <= value <= maximum:
        raise ValueError(f"{name} must be in {minimum}..{maximum}, got {value}")
    return value


def _check_choice(name: str, value, allowed) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value not in allowed:
        raise ValueError(f"{name} must be one of {sorted(allowed)}, got {value!r}")
    return value


def _check_flag(name: str, value) -> int:
    # the standard's booleans are exactly 0x00 / 0x01
    if value in (0, 1) and isinstance(value, (bool, int)):
        return int(value)
    raise ValueError(f"{name} must be a boolean (0 or 1), got {value!r}")


def _check_id(value, ide) -> int:
    maximum = EXTENDED_ID_MAX if ide else STANDARD_ID_MAX
    kind = "an extended (ide 1)" if ide else "a standard (ide 0)"
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= maximum:
        raise ValueError(f"id of {kind} frame must be in 0..0x{maximum:X}, got {value!r}")
    return value


def _check_data(value, name: str = "data") -> bytes:
    if not isinstance(value, (bytes, bytearray, memoryview)):
        raise ValueError(f"{name} must be bytes, got {type(value).__name__}")
    return bytes(value)


def _op(op_code: int, arguments: bytes) -> bytes:
    return _HEADER.pack(op_code, HEADER_BYTES + len(arguments)) + arguments


def encode(op: Operation) -> bytes:
    """The bytes of one operation, header included; ValueError naming the field and its
    allowed range for anything a receiver would refuse."""
    if isinstance(op, CanTransmit):
        ide = _check_flag("ide", op.ide)
        rtr = _check_flag("rtr", op.rtr)
        ident = _check_id(op.id, ide)
        data = _check_data(op.data)
        if len(data) > CAN_MAX_DATA_BYTES:
            raise ValueError(f"data of a CAN frame is 0..{CAN_MAX_DATA_BYTES} bytes, got {len(data)}")
        # FMI-LS-BUS 1.0 counts data bytes into the length even for a remote frame, a
        # later header revision does not: a remote frame without data reads the same
        # under both.
        if rtr and data:
            raise ValueError(f"data of a remote (rtr 1) frame must be empty, got {len(data)} bytes")
        return _op(OP_CAN_TRANSMIT, _CAN.pack(ident, ide, rtr, len(data)) + data)
    if isinstance(op, CanFdTransmit):
        ide = _check_flag("ide", op.ide)
        ident = _check_id(op.id, ide)
        brs = _check_flag("brs", op.brs)
        esi = _check_flag("esi", op.esi)
        data = _check_data(op.data)
        if len(data) not in CANFD_DATA_LENGTHS:
            raise ValueError(f"data of a CAN FD frame is 0..8, 12, 16, 20, 24, 32, 48 or 64 bytes, got {len(data)}")
        return _op(OP_CANFD_TRANSMIT, _CANFD.pack(ident, ide, brs, esi, len(data)) + data)
    if isinstance(op, CanXlTransmit):
        ide = _check_flag("ide", op.ide)
        ident = _check_id(op.id, ide)
        sec = _check_flag("sec", op.sec)
        sdt = _check_uint("sdt", op.sdt, _U8_MAX)
        vcid = _check_uint("vcid", op.vcid, _U8_MAX)
        af = _check_uint("af", op.af, _U32_MAX)
        data = _check_data(op.data)
        # a CAN XL DLC codes length - 1: an empty XL frame does not exist
        if not 1 <= len(data) <= CANXL_MAX_DATA_BYTES:
            raise ValueError(f"data of a CAN XL frame is 1..{CANXL_MAX_DATA_BYTES} bytes, got {len(data)}")
        return _op(OP_CANXL_TRANSMIT, _CANXL.pack(ident, ide, sec, sdt, vcid, af, len(data)) + data)
    if isinstance(op, (Confirm, ArbitrationLost)):
        # no ide travels with these: only the extended range can be checked
        ident = _check_uint("id", op.id, EXTENDED_ID_MAX)
        return _op(OP_CONFIRM if isinstance(op, Confirm) else OP_ARBITRATION_LOST, _ID.pack(ident))
    if isinstance(op, BusError):
        ident = _check_uint("id", op.id, EXTENDED_ID_MAX)
        code = _check_uint("error_code", op.error_code, ERROR_BROKEN_ERROR_FRAME, ERROR_BIT)
        flag = _check_uint("error_flag", op.error_flag, ERROR_FLAG_SECONDARY, ERROR_FLAG_PRIMARY)
        sender = _check_flag("is_sender", op.is_sender)
        return _op(OP_BUS_ERROR, _BUS_ERROR.pack(ident, code, flag, sender))
    if isinstance(op, BaudRateConfiguration):
        kind = _check_choice("parameter_type", op.parameter_type, _BAUD_KINDS)
        rate = _check_uint("baud_rate_bps", op.baud_rate_bps, _U32_MAX, 1)
        return _op(OP_CONFIGURATION, _BAUD.pack(kind, rate))
    if isinstance(op, ArbitrationLostConfiguration):
        behavior = _check_uint("behavior", op.behavior, ARBITRATION_LOST_DISCARD_AND_NOTIFY,
                               ARBITRATION_LOST_BUFFER_AND_RETRANSMIT)
        return _op(OP_CONFIGURATION, _BEHAVIOR.pack(CONFIG_ARBITRATION_LOST_BEHAVIOR, behavior))
    if isinstance(op, Status):
        status = _check_uint("status", op.status, STATUS_BUS_OFF, STATUS_ERROR_ACTIVE)
        return _op(OP_STATUS, _U8.pack(status))
    if isinstance(op, Wakeup):
        return _op(OP_WAKEUP, b"")
    if isinstance(op, FormatError):
        data = _check_data(op.data)
        # the operation's u32 length must hold header, dataLength and data
        if len(data) > 0xFFFF:
            raise ValueError(f"data of a Format Error is 0..65535 bytes, got {len(data)}")
        return _op(OP_FORMAT_ERROR, _DATA_LENGTH.pack(len(data)) + data)
    raise ValueError(f"op must be one of the FMI-LS-BUS CAN operations, got {type(op).__name__}")


def encode_all(ops: Iterable[Operation]) -> bytes:
    """The buffer of the operations, in order."""
    return b"".join(encode(op) for op in ops)


# ---------------------------------------------------------------------------- decoding

class _Fault(Exception):
    """An operation whose arguments are wrong: it is dropped, decoding goes on."""


def _flag(name: str, value: int) -> bool:
    if value > 1:
        raise _Fault(f"{name} is {value}, not a boolean (0 or 1)")
    return bool(value)


def _frame_id(value: int, ide: bool) -> int:
    maximum = EXTENDED_ID_MAX if ide else STANDARD_ID_MAX
    if value > maximum:
        raise _Fault(f"id 0x{value:X} is over 0x{maximum:X} for ide {int(ide)}")
    return value


def _in(name: str, value: int, low: int, high: int) -> int:
    if not low <= value <= high:
        raise _Fault(f"{name} {value} is not in {low}..{high}")
    return value


def _exact(name: str, args: bytes, size: int) -> None:
    if len(args) != size:
        raise _Fault(f"{name} length is {HEADER_BYTES + len(args)}, must be {HEADER_BYTES + size}")


def _payload(name: str, args: bytes, fixed: struct.Struct) -> tuple:
    """The fixed fields and data of a Transmit-like operation whose last fixed field is
    dataLength."""
    if len(args) < fixed.size:
        raise _Fault(f"{name} length is {HEADER_BYTES + len(args)}, under its {HEADER_BYTES + fixed.size} fixed bytes")
    fields = fixed.unpack_from(args)
    data = args[fixed.size:]
    if fields[-1] != len(data):
        raise _Fault(f"{name} dataLength {fields[-1]} disagrees with the {len(data)} data bytes its length leaves")
    return fields[:-1], data


def _decode_can(args: bytes) -> CanTransmit:
    (ident, ide, rtr), data = _payload("CAN Transmit", args, _CAN)
    ide, rtr = _flag("ide", ide), _flag("rtr", rtr)
    if len(data) > CAN_MAX_DATA_BYTES:
        raise _Fault(f"CAN Transmit has {len(data)} data bytes, over {CAN_MAX_DATA_BYTES}")
    if rtr and data:
        raise _Fault(f"CAN Transmit is a remote frame (rtr 1) with {len(data)} data bytes")
    return CanTransmit(_frame_id(ident, ide), ide, rtr, data)


def _decode_canfd(args: bytes) -> CanFdTransmit:
    (ident, ide, brs, esi), data = _payload("CAN FD Transmit", args, _CANFD)
    ide = _flag("ide", ide)
    if len(data) not in CANFD_DATA_LENGTHS:
        raise _Fault(f"CAN FD Transmit has {len(data)} data bytes, not a CAN FD length (0..8, 12..64)")
    return CanFdTransmit(_frame_id(ident, ide), ide, _flag("brs", brs), _flag("esi", esi), data)


def _decode_canxl(args: bytes) -> CanXlTransmit:
    (ident, ide, sec, sdt, vcid, af), data = _payload("CAN XL Transmit", args, _CANXL)
    ide = _flag("ide", ide)
    if not 1 <= len(data) <= CANXL_MAX_DATA_BYTES:
        raise _Fault(f"CAN XL Transmit has {len(data)} data bytes, not in 1..{CANXL_MAX_DATA_BYTES}")
    return CanXlTransmit(_frame_id(ident, ide), ide, _flag("sec", sec), sdt, vcid, af, data)


def _decode_id_only(name: str, cls, args: bytes):
    _exact(name, args, _ID.size)
    (ident,) = _ID.unpack(args)
    return cls(_in("id", ident, 0, EXTENDED_ID_MAX))


def _decode_bus_error(args: bytes) -> BusError:
    _exact("Bus Error", args, _BUS_ERROR.size)
    ident, code, flag, sender = _BUS_ERROR.unpack(args)
    return BusError(_in("id", ident, 0, EXTENDED_ID_MAX),
                    _in("errorCode", code, ERROR_BIT, ERROR_BROKEN_ERROR_FRAME),
                    _in("errorFlag", flag, ERROR_FLAG_PRIMARY, ERROR_FLAG_SECONDARY),
                    _flag("isSender", sender))


def _decode_configuration(args: bytes):
    if not args:
        raise _Fault("Configuration length is 8, it has no parameterType")
    kind = args[0]
    if kind in _BAUD_KINDS:
        _exact(f"Configuration of the {_BAUD_KINDS[kind]} baud rate", args, _BAUD.size)
        _, rate = _BAUD.unpack(args)
        return BaudRateConfiguration(kind, _in("baud rate (bit/s)", rate, 1, _U32_MAX))
    if kind == CONFIG_ARBITRATION_LOST_BEHAVIOR:
        _exact("Configuration of the arbitration lost behaviour", args, _BEHAVIOR.size)
        _, behavior = _BEHAVIOR.unpack(args)
        return ArbitrationLostConfiguration(_in("arbitrationLostBehavior", behavior,
                                                ARBITRATION_LOST_BUFFER_AND_RETRANSMIT,
                                                ARBITRATION_LOST_DISCARD_AND_NOTIFY))
    raise _Fault(f"Configuration parameterType {kind} is not in 1..4")


def _decode_status(args: bytes) -> Status:
    _exact("Status", args, _U8.size)
    return Status(_in("status", args[0], STATUS_ERROR_ACTIVE, STATUS_BUS_OFF))


def _decode_wakeup(args: bytes) -> Wakeup:
    _exact("Wakeup", args, 0)
    return Wakeup()


def _decode_format_error(args: bytes) -> FormatError:
    _, data = _payload("Format Error", args, _DATA_LENGTH)
    return FormatError(data)


_DECODERS = {
    OP_FORMAT_ERROR: _decode_format_error,
    OP_CAN_TRANSMIT: _decode_can,
    OP_CANFD_TRANSMIT: _decode_canfd,
    OP_CANXL_TRANSMIT: _decode_canxl,
    OP_CONFIRM: lambda args: _decode_id_only("Confirm", Confirm, args),
    OP_ARBITRATION_LOST: lambda args: _decode_id_only("Arbitration Lost", ArbitrationLost, args),
    OP_BUS_ERROR: _decode_bus_error,
    OP_CONFIGURATION: _decode_configuration,
    OP_STATUS: _decode_status,
    OP_WAKEUP: _decode_wakeup,
}


def decode(buffer: bytes) -> Decoded:
    """The operations of a buffer, its faults and its skipped unknown operations;
    never raises on any bytes (see the module docstring for when decoding stops)."""
    buffer = bytes(buffer)
    operations, errors, skipped = [], [], []
    offset = 0
    while offset < len(buffer):
        left = len(buffer) - offset
        if left < HEADER_BYTES:
            errors.append(f"offset {offset}: {left} bytes left, too few for an 8-byte operation header")
            break
        op_code, length = _HEADER.unpack_from(buffer, offset)
        if length < HEADER_BYTES:
            errors.append(f"offset {offset}: opCode 0x{op_code:X} length {length} is under the 8-byte header")
            break
        if length > left:
            errors.append(f"offset {offset}: opCode 0x{op_code:X} length {length} runs past the buffer "
                          f"({left} bytes left)")
            break
        decoder = _DECODERS.get(op_code)
        if decoder is None:
            skipped.append((offset, op_code))
        else:
            try:
                operations.append(decoder(buffer[offset + HEADER_BYTES:offset + length]))
            except _Fault as fault:
                errors.append(f"offset {offset}: {fault}")
        offset += length
    return Decoded(tuple(operations), tuple(errors), tuple(skipped))


def decode_strict(buffer: bytes) -> tuple:
    """The operations of a buffer; MalformedBuffer with the first fault if it has any
    (unknown operations are skipped, as in decode())."""
    decoded = decode(buffer)
    if decoded.errors:
        raise MalformedBuffer(decoded.errors)
    return decoded.operations
