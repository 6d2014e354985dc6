"""msgpack codec with validation at the boundary.

Every payload received from the bus goes through :func:`decode`, which checks,
in order: size (``MAX_PAYLOAD_BYTES``), msgpack well-formedness, the message's
JSON Schema from ``schemas/`` and that every number is finite. The loop-rate
stream types (:data:`FAST_TYPES`) are checked in one pass by
:mod:`of2.fastcheck`, equivalent to the schema plus finiteness (a Hypothesis
test against ``jsonschema`` shows it); the rest by the schema compiled with
fastjsonschema, then a finiteness walk. A failure raises :class:`of2.errors.InvalidMessage`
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

from . import fastcheck, wire
from .errors import InvalidMessage

# Validated with the one-pass checker of of2.fastcheck: the messages of the 1 kHz loop.
FAST_TYPES = ("JointState", "JointCommand", "Reference", "ControllerTelemetry", "ControllerOutput")

# Control messages may carry a sampled trajectory: they get the larger size limit.
_CONTROL_TYPES = (wire.CONTROL_REQUEST, wire.CONTROL_REPLY)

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


@functools.lru_cache(maxsize=None)
def _fast_checker(msg_type: str) -> Callable[[Any], None] | None:
    """The one-pass schema + finiteness check of :mod:`of2.fastcheck` for the
    message types that go by at the loop rate, or None (use the generic path)."""
    if msg_type not in FAST_TYPES:
        return None
    try:
        return fastcheck.compile_checker(schema(msg_type))
    except fastcheck.Unsupported:  # a schema edit beyond the fast subset: stay correct, just slower
        return None


def validate(msg_type: str, msg: Any) -> dict:
    """Check a decoded message against its schema and finiteness; return it.

    The stream types in :data:`FAST_TYPES` take :mod:`of2.fastcheck`'s one-pass
    check, proven to accept exactly what the JSON Schema plus the finiteness
    rule accept (tests/test_fastcheck.py); values outside the msgpack/JSON
    domain, and every other type, take the compiled JSON Schema.
    """
    fast = _fast_checker(msg_type)
    if fast is not None:
        try:
            fast(msg)
            return msg
        except fastcheck.Reject as exc:
            raise InvalidMessage(msg_type, str(exc)) from None
        except fastcheck.Unsure:
            pass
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
    limit = wire.MAX_CONTROL_PAYLOAD_BYTES if msg_type in _CONTROL_TYPES else wire.MAX_PAYLOAD_BYTES
    if n > limit:
        raise InvalidMessage(msg_type, f"payload of {n} bytes exceeds the {limit}-byte limit")
    try:
        msg = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise InvalidMessage(msg_type, f"not valid msgpack ({type(exc).__name__}: {exc})") from None
    return validate(msg_type, msg)


# The fields of a ControllerOutput sample that belong to its step's Reference (the rest, with
# the batch's trial_id, are its ControllerTelemetry).
_REFERENCE_FIELDS = ("q_d", "qd_d")


def split_output(msg: dict) -> list[tuple[str, dict]]:
    """The recorded messages of a validated ControllerOutput, in order: for each sample its
    ControllerTelemetry (on ``wire.TELEMETRY``) and its Reference (``wire.REFERENCE``), each
    with the batch's ``trial_id`` and their fields in the order wire version 1 sent them,
    so the recording is what it was when they travelled one by one."""
    tid = msg["trial_id"]
    out: list[tuple[str, dict]] = []
    for s in msg["samples"]:
        head = {"seq": s["seq"], "t": s["t"], "trial_id": tid}
        tel = dict(head)
        tel.update((k, v) for k, v in s.items() if k not in head and k not in _REFERENCE_FIELDS)
        ref = {**head, "q_d": s["q_d"]}
        if "qd_d" in s:
            ref["qd_d"] = s["qd_d"]
        out.append((wire.TELEMETRY, tel))
        out.append((wire.REFERENCE, ref))
    return out


def to_json(msg: dict) -> bytes:
    """Compact JSON of a validated message (MCAP message encoding ``json``).

    Floats are written in their shortest round-tripping form, so float64 comes back
    exactly. ``msg`` must have passed :func:`validate` (every number finite): orjson,
    used when installed (~1.5 µs for a JointState against ~20 µs), would write a NaN
    as null where the fallback raises ValueError. Values JSON cannot hold (bytes,
    integers beyond 64 bits, non-string keys) raise TypeError either way.
    """
    if _orjson is not None:
        # numpy scalars (a float subclass orjson refuses otherwise) are written as numbers,
        # as the json fallback does.
        return _orjson.dumps(msg, option=_orjson.OPT_SERIALIZE_NUMPY)
    return _JSON.encode(msg).encode()


try:
    import orjson as _orjson
except ImportError:  # pragma: no cover - a dependency; the fallback is only slower
    _orjson = None
# One encoder for every message: json.dumps with options builds a new JSONEncoder per
# call, which costs as much as encoding a JointState.
_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=False)
