"""Foxglove well-known messages, built as JSON from poses, joint states and events.

Recordings carry, beside the bus channels, a few channels that Foxglove (and
Lichtblick) understand by their schema *name*: ``foxglove.FrameTransforms``
(the 3D panel's transform tree), ``foxglove.SceneUpdate`` (primitives for the
links, table, object), ``foxglove.JointStates`` and ``foxglove.Log`` (the Log
panel). Every one is schema encoding ``jsonschema``, message encoding ``json``.

Where the JSON Schemas come from
--------------------------------
foxglove-sdk (Python) ships Foxglove's message definitions as protobuf
``FileDescriptorSet`` s (``foxglove.messages.<Type>.get_schema()``), not as JSON
Schema. Foxglove's published JSON Schemas are generated from those same
definitions, so :func:`json_schema` derives them at run time from the installed
package with the same mapping (``google.protobuf.Timestamp`` → ``{sec, nsec}``
"time", ``Duration`` → "duration", double → number, uint32/fixed32 → integer ≥ 0,
bytes → base64 string, enums → ``oneOf`` of ``const`` values, repeated → array,
every field required unless the definition marks it optional). Nothing is
vendored: a newer SDK brings its newer definitions. Field descriptions are not
in the descriptors and are left out.

Everything here is pure: numbers in, JSON-able dicts out (no MuJoCo, no bus).
Quaternions are given as MuJoCo does, (w, x, y, z), and written as Foxglove
wants, {x, y, z, w}. Positions m, angles rad, times ns since the Unix epoch.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from typing import Any, Iterator, Sequence

# --- recording channels (MCAP topics ``<namespace>/<suffix>``; not bus keys) ----
VIZ_TRANSFORMS = "viz/transforms"  # moving joints at the 3D rate
VIZ_TRANSFORMS_STATIC = "viz/transforms_static"  # welded frames, re-sent every second of sim time
VIZ_SCENE = "viz/scene"
VIZ_JOINT_STATES = "viz/joint_states"
VIZ_LOG = "viz/log"

FOXGLOVE_TYPES = {
    VIZ_TRANSFORMS: "foxglove.FrameTransforms",
    VIZ_TRANSFORMS_STATIC: "foxglove.FrameTransforms",
    VIZ_SCENE: "foxglove.SceneUpdate",
    VIZ_JOINT_STATES: "foxglove.JointStates",
    VIZ_LOG: "foxglove.Log",
}
VIZ_KEYS = tuple(FOXGLOVE_TYPES)

WORLD_FRAME = "world"

# foxglove.Log levels (Log.Level): our Event levels map one to one.
LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4, "fatal": 5}


class FoxgloveUnavailable(RuntimeError):
    """foxglove-sdk is not installed or does not define a message type we need."""


# ================================================================== JSON Schemas
# A minimal reader of the protobuf wire format, enough for descriptor.proto's
# FileDescriptorSet / FileDescriptorProto / DescriptorProto / FieldDescriptorProto /
# EnumDescriptorProto (field numbers from google/protobuf/descriptor.proto).

def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        b = buf[i]
        i += 1
        result |= (b & 0x7F) << shift
        shift += 7
        if b < 0x80:
            return result, i


def _pb_fields(buf: bytes) -> Iterator[tuple[int, Any]]:
    """(field number, value) of one encoded protobuf message; length-delimited values as bytes."""
    i, n = 0, len(buf)
    while i < n:
        key, i = _varint(buf, i)
        num, wire_type = key >> 3, key & 7
        if wire_type == 0:
            val, i = _varint(buf, i)
        elif wire_type == 2:
            ln, i = _varint(buf, i)
            val = buf[i:i + ln]
            i += ln
        elif wire_type == 1:
            val, i = buf[i:i + 8], i + 8
        elif wire_type == 5:
            val, i = buf[i:i + 4], i + 4
        else:
            raise FoxgloveUnavailable(f"unsupported protobuf wire type {wire_type} in a Foxglove descriptor")
        yield num, val


@dataclass(frozen=True)
class _Field:
    name: str
    label: int  # 3 = repeated
    type: int  # FieldDescriptorProto.Type
    type_name: str  # ".pkg.Msg" for messages and enums
    optional: bool  # proto3 ``optional``


_TYPE_DOUBLE, _TYPE_FLOAT = 1, 2
_SIGNED = {3, 5, 15, 16, 17, 18}  # int64 int32 sfixed32 sfixed64 sint32 sint64
_UNSIGNED = {4, 6, 7, 13}  # uint64 fixed64 fixed32 uint32
_TYPE_BOOL, _TYPE_STRING, _TYPE_MESSAGE, _TYPE_BYTES, _TYPE_ENUM = 8, 9, 11, 12, 14


def _parse_descriptor_set(data: bytes) -> tuple[dict[str, list[_Field]], dict[str, list[tuple[str, int]]]]:
    """Messages ``{".pkg.Name": [fields]}`` and enums ``{".pkg.Msg.Enum": [(name, value)]}``."""
    messages: dict[str, list[_Field]] = {}
    enums: dict[str, list[tuple[str, int]]] = {}

    def enum(prefix: str, buf: bytes) -> None:
        name, values = "", []
        for num, val in _pb_fields(buf):
            if num == 1:
                name = val.decode()
            elif num == 2:
                vname, vnum = "", 0
                for n2, v2 in _pb_fields(val):
                    if n2 == 1:
                        vname = v2.decode()
                    elif n2 == 2:
                        vnum = v2 if v2 < 2**63 else v2 - 2**64
                values.append((vname, vnum))
        enums[f"{prefix}.{name}"] = values

    def message(prefix: str, buf: bytes) -> None:
        name, fields, nested, nested_enums = "", [], [], []
        for num, val in _pb_fields(buf):
            if num == 1:
                name = val.decode()
            elif num == 2:
                f = {"name": "", "label": 1, "type": 0, "type_name": "", "optional": False}
                for n2, v2 in _pb_fields(val):
                    if n2 == 1:
                        f["name"] = v2.decode()
                    elif n2 == 4:
                        f["label"] = v2
                    elif n2 == 5:
                        f["type"] = v2
                    elif n2 == 6:
                        f["type_name"] = v2.decode()
                    elif n2 == 17:
                        f["optional"] = bool(v2)
                fields.append(_Field(**f))
            elif num == 3:
                nested.append(val)
            elif num == 4:
                nested_enums.append(val)
        full = f"{prefix}.{name}"
        messages[full] = fields
        for buf2 in nested:
            message(full, buf2)
        for buf2 in nested_enums:
            enum(full, buf2)

    for num, file_buf in _pb_fields(data):
        if num != 1:
            continue
        package = ""
        msgs, file_enums = [], []
        for n2, v2 in _pb_fields(file_buf):
            if n2 == 2:
                package = v2.decode()
            elif n2 == 4:
                msgs.append(v2)
            elif n2 == 5:
                file_enums.append(v2)
        prefix = f".{package}" if package else ""
        for buf in msgs:
            message(prefix, buf)
        for buf in file_enums:
            enum(prefix, buf)
    return messages, enums


def _title(type_name: str) -> str:
    """``.foxglove.Log.Level`` → ``foxglove.LogLevel`` (the SDK's and Foxglove's naming)."""
    parts = type_name.lstrip(".").split(".")
    return parts[0] + "." + "".join(parts[1:])


def _schema_for(type_name: str, messages: dict, enums: dict) -> dict:
    if type_name == ".google.protobuf.Timestamp":
        return {"type": "object", "title": "time",
                "properties": {"sec": {"type": "integer", "minimum": 0},
                               "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
    if type_name == ".google.protobuf.Duration":
        return {"type": "object", "title": "duration",
                "properties": {"sec": {"type": "integer"},
                               "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999}}}
    try:
        fields = messages[type_name]
    except KeyError:
        raise FoxgloveUnavailable(f"the Foxglove descriptors do not define {type_name}") from None
    props: dict[str, Any] = {}
    required = []
    for f in fields:
        if f.type in (_TYPE_DOUBLE, _TYPE_FLOAT):
            s: dict[str, Any] = {"type": "number"}
        elif f.type in _SIGNED:
            s = {"type": "integer"}
        elif f.type in _UNSIGNED:
            s = {"type": "integer", "minimum": 0}
        elif f.type == _TYPE_BOOL:
            s = {"type": "boolean"}
        elif f.type == _TYPE_STRING:
            s = {"type": "string"}
        elif f.type == _TYPE_BYTES:
            s = {"type": "string", "contentEncoding": "base64"}
        elif f.type == _TYPE_ENUM:
            s = {"title": _title(f.type_name),
                 "oneOf": [{"title": n, "const": v} for n, v in enums.get(f.type_name, [])]}
        elif f.type == _TYPE_MESSAGE:
            s = _schema_for(f.type_name, messages, enums)
        else:
            raise FoxgloveUnavailable(f"unsupported field type {f.type} in {type_name}.{f.name}")
        if f.label == 3:
            s = {"type": "array", "items": s}
        props[f.name] = s
        if not f.optional:
            required.append(f.name)
    return {"title": _title(type_name), "type": "object", "properties": props, "required": required}


@functools.lru_cache(maxsize=None)
def json_schema(schema_name: str) -> dict:
    """Foxglove's JSON Schema of ``schema_name`` (e.g. ``"foxglove.FrameTransforms"``).

    Derived from the protobuf definitions that the installed foxglove-sdk ships.

    Raises:
        FoxgloveUnavailable: foxglove-sdk missing, or it has no such type.
    """
    if not schema_name.startswith("foxglove."):
        raise FoxgloveUnavailable(f"{schema_name!r} is not a Foxglove schema name")
    try:
        # inside the try: recording goes on without the Foxglove schemas (below)
        import foxglove.messages as fm
    except ImportError as exc:  # the project depends on it, but keep recording possible without
        raise FoxgloveUnavailable(f"foxglove-sdk is not installed ({exc})") from None
    cls = getattr(fm, schema_name.split(".", 1)[1], None)
    if cls is None:
        raise FoxgloveUnavailable(f"foxglove-sdk {getattr(fm, '__version__', '')} has no {schema_name}")
    sch = cls.get_schema()
    if sch.encoding != "protobuf" or sch.name != schema_name:
        raise FoxgloveUnavailable(f"unexpected schema {sch.name} ({sch.encoding}) for {schema_name}")
    messages, enums = _parse_descriptor_set(bytes(sch.data))
    out = _schema_for("." + schema_name, messages, enums)
    out["$comment"] = "Derived at run time from the foxglove-sdk protobuf definitions (of2)"
    return out


@functools.lru_cache(maxsize=None)
def schema_text(schema_name: str) -> str:
    """:func:`json_schema` as the text an MCAP Schema record holds."""
    return json.dumps(json_schema(schema_name), separators=(",", ":"))


# ================================================================== messages

def stamp(ns: int) -> dict[str, int]:
    """Foxglove time ``{sec, nsec}`` of ``ns`` nanoseconds since the Unix epoch (≥ 0)."""
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _vec(p: Sequence[float]) -> dict[str, float]:
    return {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}


def _quat(q_wxyz: Sequence[float]) -> dict[str, float]:
    return {"x": float(q_wxyz[1]), "y": float(q_wxyz[2]), "z": float(q_wxyz[3]), "w": float(q_wxyz[0])}


def frame_transforms(stamp_ns: int, parents: Sequence[str], children: Sequence[str],
                     positions: Sequence[Sequence[float]], quats_wxyz: Sequence[Sequence[float]]) -> dict:
    """``foxglove.FrameTransforms``: child frame i sits at ``positions[i]`` (m) with
    orientation ``quats_wxyz[i]`` (w, x, y, z) in frame ``parents[i]``."""
    st = stamp(stamp_ns)
    return {"transforms": [
        {"timestamp": st, "parent_frame_id": p, "child_frame_id": c, "translation": _vec(t), "rotation": _quat(q)}
        for p, c, t, q in zip(parents, children, positions, quats_wxyz)]}


@functools.lru_cache(maxsize=64)
def _transforms_template(parents: tuple[str, ...], children: tuple[str, ...]) -> str:
    """``%s`` template of a FrameTransforms message: per transform the stamp, then
    translation x y z and rotation x y z w."""
    one = ('{"timestamp":%%s,"parent_frame_id":%s,"child_frame_id":%s,'
           '"translation":{"x":%%s,"y":%%s,"z":%%s},"rotation":{"x":%%s,"y":%%s,"z":%%s,"w":%%s}}')
    return '{"transforms":[' + ",".join(one % (json.dumps(p), json.dumps(c)) for p, c in zip(parents, children)) + "]}"


def frame_transforms_json(stamp_ns: int, parents: Sequence[str], children: Sequence[str],
                          positions: Sequence[Sequence[float]], quats_wxyz: Sequence[Sequence[float]]) -> bytes:
    """``to_json(frame_transforms(...))``, byte for byte, without building the dicts: the
    recorder writes one every 20 ms of simulated time, so this is its hot path.

    Raises:
        ValueError: a non-finite number (JSON has none).
    """
    stamp_txt = '{"sec":%d,"nsec":%d}' % divmod(int(stamp_ns), 1_000_000_000)
    nums: list[float] = []
    for t, q in zip(positions, quats_wxyz):
        nums += (float(t[0]), float(t[1]), float(t[2]), float(q[1]), float(q[2]), float(q[3]), float(q[0]))
    # json's C encoder writes the floats (repr, round-trip exact) and refuses NaN / Inf
    txt = json.dumps(nums, allow_nan=False)[1:-1].split(", ") if nums else []
    args: list[str] = []
    for k in range(0, len(txt), 7):
        args.append(stamp_txt)
        args += txt[k:k + 7]
    return (_transforms_template(tuple(parents), tuple(children)) % tuple(args)).encode()


@dataclass(frozen=True)
class Primitive:
    """One shape attached to a frame, in Foxglove's terms.

    Attributes:
        frame: frame the shape is attached to (a body name).
        kind: ``"cube"``, ``"cylinder"`` or ``"sphere"``.
        size: full extents (m): cube x y z; cylinder diameter, diameter, height
            (axis along z); sphere diameter ×3.
        position: centre in ``frame`` (m), (3,).
        quat_wxyz: orientation in ``frame``, (w, x, y, z).
        rgba: colour, each in [0, 1].
        name: the geom's name, for the entity metadata.
    """

    frame: str
    kind: str
    size: tuple[float, float, float]
    position: tuple[float, float, float]
    quat_wxyz: tuple[float, float, float, float]
    rgba: tuple[float, float, float, float]
    name: str = ""


_KIND_FIELD = {"cube": "cubes", "cylinder": "cylinders", "sphere": "spheres"}


def scene_update(stamp_ns: int, primitives: Sequence[Primitive], *, entity_prefix: str = "of2/") -> dict:
    """``foxglove.SceneUpdate`` with one frame-locked, never-expiring entity per frame
    (id ``<entity_prefix><frame>``) holding that frame's primitives."""
    st = stamp(stamp_ns)
    by_frame: dict[str, dict] = {}
    for p in primitives:
        if p.kind not in _KIND_FIELD:
            raise ValueError(f"primitive kind must be cube, cylinder or sphere, not {p.kind!r}")
        ent = by_frame.get(p.frame)
        if ent is None:
            ent = by_frame[p.frame] = {
                "timestamp": st, "frame_id": p.frame, "id": entity_prefix + p.frame,
                "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True, "metadata": [],
                "arrows": [], "cubes": [], "spheres": [], "cylinders": [], "lines": [],
                "triangles": [], "texts": [], "models": []}
        shape: dict[str, Any] = {
            "pose": {"position": _vec(p.position), "orientation": _quat(p.quat_wxyz)},
            "size": _vec(p.size),
            "color": {"r": float(p.rgba[0]), "g": float(p.rgba[1]), "b": float(p.rgba[2]), "a": float(p.rgba[3])}}
        if p.kind == "cylinder":
            shape["bottom_scale"] = 1.0
            shape["top_scale"] = 1.0
        ent[_KIND_FIELD[p.kind]].append(shape)
        if p.name:
            ent["metadata"].append({"key": f"geom{len(ent['metadata'])}", "value": p.name})
    return {"deletions": [], "entities": list(by_frame.values())}


def joint_states(stamp_ns: int, names: Sequence[str], position: Sequence[float],
                 velocity: Sequence[float] | None = None, effort: Sequence[float] | None = None) -> dict:
    """``foxglove.JointStates``: rad, rad/s, N·m per named joint."""
    joints = []
    for i, n in enumerate(names):
        j: dict[str, Any] = {"name": n, "position": float(position[i])}
        if velocity is not None:
            j["velocity"] = float(velocity[i])
        if effort is not None:
            j["effort"] = float(effort[i])
        joints.append(j)
    return {"timestamp": stamp(stamp_ns), "joints": joints}


def log(stamp_ns: int, event: dict) -> dict:
    """``foxglove.Log`` of one of our Event messages: level, source as ``name``,
    ``[code] text`` as ``message``."""
    text = str(event.get("text", ""))
    code = event.get("code")
    return {"timestamp": stamp(stamp_ns), "level": LOG_LEVELS.get(event.get("level"), 0),
            "message": f"[{code}] {text}" if code else text, "name": str(event.get("source", "")),
            "file": "", "line": 0}


def to_json(msg: dict) -> bytes:
    """Compact JSON (the MCAP message encoding); floats round-trip float64."""
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()

