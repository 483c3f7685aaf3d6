"""What kind of frame a python-can message is, for receivers that take only one kind.

Every receiver of the package (the ECUs, the gateway, the bus monitor, the FMUs) takes
classic data frames with an 11-bit id, and CAN FD data frames where the scenario's
security profile puts them (can_bus.protection); anything else is counted by its kind
and ignored, never raised on: a frame on the bus must not stop a run.
"""

from __future__ import annotations

from collections import Counter

CLASSIC = "classic"      # 11-bit id data frame, 0..8 bytes
FD = "fd"                # CAN FD data frame (11- or 29-bit id)
EXTENDED = "extended"    # 29-bit id classic data frame
REMOTE = "remote"        # remote transmission request
ERROR = "error"          # error frame (SocketCAN's CAN_ERR_FLAG)
MALFORMED = "malformed"  # a message no controller could put on the wire (id or length out of range)
KINDS = (CLASSIC, FD, EXTENDED, REMOTE, ERROR, MALFORMED)

_STD_ID_MAX = 0x7FF
_EXT_ID_MAX = 0x1FFFFFFF
_FD_LENGTHS = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))


def frame_kind(msg) -> str:
    """The kind of msg (one of KINDS). Never raises on a can.Message."""
    try:
        if msg.is_error_frame:
            return ERROR
        fid = int(msg.arbitration_id)
        extended = bool(msg.is_extended_id)
        if not 0 <= fid <= (_EXT_ID_MAX if extended else _STD_ID_MAX):
            return MALFORMED
        if msg.is_remote_frame:
            return REMOTE if not msg.is_fd else MALFORMED
        n = len(msg.data) if msg.data is not None else 0
        if msg.is_fd:
            return FD if n in _FD_LENGTHS else MALFORMED
        if n > 8:
            return MALFORMED
        return EXTENDED if extended else CLASSIC
    except (TypeError, ValueError, AttributeError):
        return MALFORMED


class KindCounter(Counter):
    """Frames ignored by kind: {kind: count}, only kinds seen."""

    def ignore(self, kind: str) -> None:
        self[kind] += 1
