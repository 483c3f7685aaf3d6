"""The SecOC keys: one AES-128 key per sending node (ECU_n signs ActuatorCmd_n,
VehicleState_n and IdsAlarm_n; the rig, RIG, its RigAlarm), held in a KeyRing that
never shows them.

A key file is JSON, written with mode 0600 (`fmu-setm keys generate SCENARIO --out
keys.json`, keys from the operating system's random source):

    {"format": "fmu-setm-keys", "version": 1, "algorithm": "AES-128-CMAC",
     "keys": {"ECU_1": "<32 hex digits>", ...}}

derive_keys(seed, nodes) makes keys from a scenario's seed with HKDF-SHA256 (the
cryptography package): FOR TESTS AND REPRODUCIBLE STUDIES ONLY, since anyone who has the
scenario has the keys. A scenario gets them only with `[security] derived_keys = true`
(fmu_setm.scenario.model.SecuritySection), never on a real bus.

Nothing here puts key bytes in a repr, a str or an exception message; error messages
name the node and the rule, never the value.
"""

from __future__ import annotations

import json
import os
import secrets
import stat
from pathlib import Path
from typing import Iterable, Iterator, Mapping

from cryptography.hazmat.primitives import hashes
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

from .dbc import RIG_NODE, ecu_node

KEY_BYTES = 16        # AES-128
KEY_FILE_FORMAT = "fmu-setm-keys"
KEY_FILE_VERSION = 1
ALGORITHM = "AES-128-CMAC"
KEY_FILE_MODE = 0o600
# a key file is a few hundred bytes per node: anything much larger is not one (and a
# device such as /dev/zero would be read until memory runs out)
MAX_KEY_FILE_BYTES = 64 * 1024
# HKDF's info string: binds derived keys to this use, so the same seed used elsewhere
# gives other bytes
_KDF_INFO_PREFIX = b"fmu-setm secoc test key v1 "


def sending_nodes(n_vehicles: int) -> list[str]:
    """The nodes that send secured frames in a platoon of n_vehicles: ECU_1..ECU_n, and
    the rig (RIG), which signs its alarm frame (RigAlarm)."""
    if n_vehicles < 1:
        raise ValueError(f"n_vehicles must be >= 1, got {n_vehicles}")
    return [ecu_node(n) for n in range(1, n_vehicles + 1)] + [RIG_NODE]


class KeyRing(Mapping[str, bytes]):
    """node name -> 16-byte key. A Mapping, so `ring["ECU_1"]` is the key; repr and
    str name the nodes and where the keys came from, never the bytes."""

    __slots__ = ("_keys", "source")

    def __init__(self, keys: Mapping[str, bytes], source: str = "given"):
        checked: dict[str, bytes] = {}
        for node, key in keys.items():
            if not isinstance(node, str) or not node:
                raise ValueError("key ring: node names must be non-empty strings")
            if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_BYTES:
                raise ValueError(f"key ring: the key of {node} must be {KEY_BYTES} bytes (AES-128)")
            checked[node] = bytes(key)
        self._keys = checked
        self.source = source

    def __getitem__(self, node: str) -> bytes:
        try:
            return self._keys[node]
        except KeyError:
            raise KeyError(f"no key for node {node}") from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._keys)

    def __len__(self) -> int:
        return len(self._keys)

    def __repr__(self) -> str:
        return f"KeyRing({len(self._keys)} keys: {', '.join(self._keys)}; {self.source})"

    __str__ = __repr__

    # immutable: copies share it (an FMU's getFMUstate deep-copies what holds it)
    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self

    def __reduce__(self):
        # a key ring is not pickled (into a worker, a cache, a log): pass the file instead
        raise TypeError("a KeyRing is not pickled; pass its key file")

    def to_json(self) -> str:
        """The key file's text. It holds the keys: write it only through write_keys."""
        return json.dumps({"format": KEY_FILE_FORMAT, "version": KEY_FILE_VERSION, "algorithm": ALGORITHM,
                           "keys": {node: key.hex() for node, key in self._keys.items()}}, indent=2) + "\n"


def generate_keys(nodes: Iterable[str]) -> KeyRing:
    """A fresh random key per node, from the operating system (secrets)."""
    return KeyRing({node: secrets.token_bytes(KEY_BYTES) for node in nodes}, source="generated")


def derive_keys(seed: int, nodes: Iterable[str]) -> KeyRing:
    """Keys derived from seed with HKDF-SHA256, one per node. FOR TESTS ONLY: anyone who
    knows the seed (it is in the scenario) knows the keys."""
    seed_bytes = str(int(seed)).encode("ascii")
    keys = {}
    for node in nodes:
        kdf = HKDF(algorithm=hashes.SHA256(), length=KEY_BYTES, salt=None,
                   info=_KDF_INFO_PREFIX + node.encode("utf-8"))
        keys[node] = kdf.derive(seed_bytes)
    return KeyRing(keys, source=f"derived from seed {int(seed)} (tests only)")


def write_keys(ring: KeyRing, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write ring to path as a key file readable by its owner only (mode 0600). The
    file is created with that mode, so the keys are never readable by others, not even
    for a moment; an existing file is refused unless overwrite."""
    path = Path(path)
    # O_NOFOLLOW: a symlink at path is refused, not followed to overwrite what it names
    flags = os.O_WRONLY | os.O_CREAT | os.O_NOFOLLOW | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        fd = os.open(path, flags, KEY_FILE_MODE)
    except FileExistsError:
        raise ValueError(f"{path} exists; not overwriting a key file") from None
    except OSError as exc:
        if path.is_symlink():
            raise ValueError(f"{path} is a symbolic link; not following it to write keys (remove it, or "
                             "give the file it points to)") from None
        raise ValueError(f"{path}: cannot write a key file there ({exc.strerror})") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ValueError(f"{path} is not a regular file; not writing keys into it")
    except BaseException:
        os.close(fd)
        raise
    try:
        os.fchmod(fd, KEY_FILE_MODE)   # an existing file being overwritten keeps its old mode otherwise
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            fd = -1
            f.write(ring.to_json())
    finally:
        if fd >= 0:
            os.close(fd)
    return path


def _read_private(path: Path) -> str:
    """The text of the key file at path, read only if it is what a key file must be (as
    ssh treats a private key): a regular file (not a FIFO, which would block, nor a
    device), at most MAX_KEY_FILE_BYTES, owned by this user and neither readable nor
    writable by group or others. Checked on the open file, so nothing can swap it
    between the check and the read. ValueError names the rule and the fix."""
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise ValueError(f"key file {path} is not a regular file; give the JSON file "
                             "`fmu-setm keys generate` wrote")
        if info.st_size > MAX_KEY_FILE_BYTES:
            raise ValueError(f"key file {path} is {info.st_size} bytes, more than a key file's "
                             f"{MAX_KEY_FILE_BYTES}; give the JSON file `fmu-setm keys generate` wrote")
        if hasattr(os, "geteuid") and info.st_uid != os.geteuid():
            raise ValueError(f"key file {path} belongs to user id {info.st_uid}, not to this user "
                             f"({os.geteuid()}); keys are read only from the user's own files")
        if info.st_mode & 0o077:
            raise ValueError(f"key file {path} has mode {stat.S_IMODE(info.st_mode):04o}: group or others "
                             f"may read or change it; chmod 600 {path}")
        with os.fdopen(fd, "rb") as f:
            fd = -1
            data = f.read(MAX_KEY_FILE_BYTES + 1)
    finally:
        if fd >= 0:
            os.close(fd)
    if len(data) > MAX_KEY_FILE_BYTES:
        raise ValueError(f"key file {path} grew past {MAX_KEY_FILE_BYTES} bytes while read")
    return data.decode("utf-8")


def load_keys(path: str | Path, nodes: Iterable[str] | None = None) -> KeyRing:
    """The key ring in the key file at path; ValueError (naming the file and the rule,
    never a key) for a missing, unreadable or invalid file, or, given nodes, one that
    lacks a key for any of them."""
    path = Path(path)
    try:
        text = _read_private(path)
    except FileNotFoundError:
        raise ValueError(f"key file {path} not found; write one with `fmu-setm keys generate`") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"key file {path} cannot be read ({type(exc).__name__})") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        # the position only: the message of a JSON error may quote the document
        raise ValueError(f"key file {path} is not valid JSON (line {exc.lineno}, column {exc.colno})") from None
    if not isinstance(data, dict) or data.get("format") != KEY_FILE_FORMAT:
        raise ValueError(f"key file {path}: not an fmu-setm key file (\"format\": \"{KEY_FILE_FORMAT}\")")
    if data.get("version") != KEY_FILE_VERSION:
        raise ValueError(f"key file {path}: version must be {KEY_FILE_VERSION}")
    if data.get("algorithm", ALGORITHM) != ALGORITHM:
        raise ValueError(f"key file {path}: algorithm must be {ALGORITHM}")
    raw = data.get("keys")
    if not isinstance(raw, dict) or not raw:
        raise ValueError(f"key file {path}: \"keys\" must be an object of node: key")
    keys = {}
    for node, value in raw.items():
        if not isinstance(value, str) or len(value) != 2 * KEY_BYTES:
            raise ValueError(f"key file {path}: the key of {node} must be {2 * KEY_BYTES} hex digits (AES-128)")
        try:
            keys[node] = bytes.fromhex(value)
        except ValueError:
            raise ValueError(f"key file {path}: the key of {node} must be {2 * KEY_BYTES} hex digits "
                             "(AES-128)") from None
    if nodes is not None:
        missing = [n for n in nodes if n not in keys]
        if missing:
            raise ValueError(f"key file {path}: no key for {', '.join(missing)}")
    return KeyRing(keys, source=f"from {path}")


def scenario_keys(n_vehicles: int, key_file: str | Path, seed: int,
                  base_dir: str | Path | None = None) -> KeyRing:
    """The keys of a scenario's [security] section: loaded from key_file (relative to
    base_dir, the scenario file's folder, when not absolute), or, for key_file "",
    derived from the scenario's seed (tests only)."""
    nodes = sending_nodes(n_vehicles)
    if not str(key_file):
        return derive_keys(seed, nodes)
    path = Path(key_file)
    if not path.is_absolute() and base_dir is not None:
        path = Path(base_dir) / path
    return load_keys(path, nodes)
