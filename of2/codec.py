"""msgpack codec with validation at the boundary.

Every payload received from the bus goes through :func:`decode`, which checks,
in order: size (``MAX_PAYLOAD_BYTES``), msgpack well-formedness, the message's
JSON Schema from ``schemas/`` (compiled once with fastjsonschema), and that
every number is finite. A failure raises :class:`of2.errors.InvalidMessage`
naming the message type and the reason; nothing half-decoded escapes.
"""

from __future__ import annotations

import functools
import json
import math
import os
from pathlib import Path
from typing import Any, Callable

import fastjsonschema
import msgpack

from . import wire
from .errors import InvalidMessage

_REPO_SCHEMAS = Path(__file__).resolve().parent.parent / "schemas"


def schemas_dir() -> Path:
    """Directory holding one ``<MessageType>.json`` per message.

    ``OF2_SCHEMAS_DIR`` overrides the default (the repository's ``schemas/``),
    for installs where the package does not sit beside it (the Docker image).
    """
    env = os.environ.get("OF2_SCHEMAS_DIR")
    return Path(env) if env else _REPO_SCHEMAS


@functools.lru_cache(maxsize=None)
def schema_text(msg_type: str) -> str:
    """The JSON Schema of ``msg_type`` as text (what the MCAP channel stores)."""
    if msg_type not in wire.ALL_MESSAGE_TYPES:
        raise KeyError(f"unknown message type {msg_type!r}; known: {', '.join(wire.ALL_MESSAGE_TYPES)}")
    path = schemas_dir() / f"{msg_type}.json"
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise FileNotFoundError(
            f"schema {path} is missing; set OF2_SCHEMAS_DIR to the project's schemas/ folder"
        ) from exc


@functools.lru_cache(maxsize=None)
def schema(msg_type: str) -> dict:
    """The parsed JSON Schema of ``msg_type``."""
    return json.loads(schema_text(msg_type))


@functools.lru_cache(maxsize=None)
def _validator(msg_type: str) -> Callable[[Any], Any]:
    return fastjsonschema.compile(schema(msg_type))


def _all_finite(obj: Any) -> bool:
    """True when every float inside ``obj`` (nested lists/dicts) is finite."""
    if isinstance(obj, float):
        return math.isfinite(obj)
    if isinstance(obj, (list, tuple)):
        return all(_all_finite(x) for x in obj)
    if isinstance(obj, dict):
        return all(_all_finite(v) for v in obj.values())
    return True


def validate(msg_type: str, msg: Any) -> dict:
    """Check a decoded message against its schema and finiteness; return it."""
    try:
        _validator(msg_type)(msg)
    except fastjsonschema.JsonSchemaValueException as exc:
        raise InvalidMessage(msg_type, exc.message) from None
    if not _all_finite(msg):
        raise InvalidMessage(msg_type, "non-finite number (NaN or Inf)")
    return msg


def encode(msg: dict) -> bytes:
    """msgpack bytes of a message map (floats as float64)."""
    return msgpack.packb(msg, use_bin_type=True)


def decode(msg_type: str, payload: bytes | bytearray | memoryview) -> dict:
    """Bytes from the bus → validated message map, or InvalidMessage."""
    n = len(payload)
    if n > wire.MAX_PAYLOAD_BYTES:
        raise InvalidMessage(msg_type, f"payload of {n} bytes exceeds the {wire.MAX_PAYLOAD_BYTES}-byte limit")
    try:
        msg = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise InvalidMessage(msg_type, f"not valid msgpack ({type(exc).__name__}: {exc})") from None
    return validate(msg_type, msg)


def to_json(msg: dict) -> bytes:
    """Compact JSON of a validated message (MCAP message encoding ``json``).

    Python's float repr round-trips float64 exactly, so nothing is lost.
    """
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()
