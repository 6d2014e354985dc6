"""What a Foxglove-compatible viewer (Lichtblick, Foxglove) accepts from our recordings,
written down in Python so that the default suite can check it without a browser.

Two parts:

* :func:`viewer_datatypes` applies the rules of the viewer's JSON-Schema parser
  (``parseJsonSchema`` in Lichtblick's ``packages/mcap-support``, forked from Foxglove's)
  to one channel schema: a schema it refuses makes the viewer drop the whole channel
  ("Error in topic …"). What it accepts: an object root; per property a ``type`` of
  boolean, string (plain or ``contentEncoding: base64``), number, integer, object (its own
  properties, recursively) or array whose ``items`` is one of those; a ``oneOf`` only
  when every alternative is a numeric ``const`` (an enum). Anything else, ``null``,
  a list of types, a ``oneOf`` of types or an array without ``items``, is refused.
* :func:`layout_problems` reads a layout file the way the viewer's panels read their
  configs: the 3D panel's display settings under ``scene.transforms`` (its top-level
  ``transforms`` maps ``frame:<name>`` to that frame's settings), topics and frames that a
  recording has, and Plot paths in the viewer's message-path syntax that resolve,
  through the datatypes above, to a numeric field.

The real viewer is exercised by ``scripts/viewer-check.sh`` (docs/recordings.md).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any


class ViewerRefuses(ValueError):
    """The viewer's JSON-Schema parser would refuse this schema (and drop its channel)."""


@dataclass(frozen=True)
class Field:
    name: str
    type: str  # bool, string, float64, int32, uint32, uint8, or a nested type's name
    is_array: bool = False
    is_complex: bool = False
    is_constant: bool = False


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _integer_type(schema: dict) -> str:
    unsigned = (_is_number(schema.get("minimum")) and schema["minimum"] >= 0) or \
        (_is_number(schema.get("exclusiveMinimum")) and schema["exclusiveMinimum"] >= 0)
    return "uint32" if unsigned else "int32"


def viewer_datatypes(schema: Any, type_name: str) -> dict[str, list[Field]]:
    """The datatypes (type name → fields) the viewer derives from ``schema``, or
    :class:`ViewerRefuses` naming the field it stops at."""
    out: dict[str, list[Field]] = {}

    def walk(node: Any, name: str, path: list[str]) -> None:
        if not isinstance(node, dict) or node.get("type") != "object":
            got = node.get("type") if isinstance(node, dict) else node
            raise ViewerRefuses(f"{'.'.join(path) or 'the schema'}: expected \"type\": \"object\", got {got!r}")
        props = node.get("properties", {})
        if not isinstance(props, dict):
            raise ViewerRefuses(f"{'.'.join(path) or 'the schema'}: properties is not an object")
        fields: list[Field] = []
        for fname, fs in props.items():
            where = ".".join(path + [fname])
            if not isinstance(fs, dict):
                raise ViewerRefuses(f"{where}: its schema is not an object")
            if isinstance(fs.get("oneOf"), list):
                alts = fs["oneOf"]
                if not all(isinstance(a, dict) and _is_number(a.get("const")) for a in alts):
                    raise ViewerRefuses(f"{where}: oneOf alternatives must have number values")
                fields += [Field(str(a.get("title")), "uint32", is_constant=True) for a in alts]
                fields.append(Field(fname, "uint32"))
                continue
            kind = fs.get("type")
            if kind == "boolean":
                fields.append(Field(fname, "bool"))
            elif kind == "string":
                enc = fs.get("contentEncoding")
                if enc is None:
                    fields.append(Field(fname, "string"))
                elif enc == "base64":
                    fields.append(Field(fname, "uint8", is_array=True))
                else:
                    raise ViewerRefuses(f"{where}: unsupported contentEncoding {enc!r}")
            elif kind == "number":
                fields.append(Field(fname, "float64"))
            elif kind == "integer":
                fields.append(Field(fname, _integer_type(fs)))
            elif kind == "object":
                walk(fs, f"{name}.{fname}", path + [fname])
                fields.append(Field(fname, f"{name}.{fname}", is_complex=True))
            elif kind == "array":
                items = fs.get("items")
                if not isinstance(items, dict):
                    raise ViewerRefuses(f"{where}: an array needs one items schema, got {items!r}")
                ikind = items.get("type")
                if ikind == "boolean":
                    fields.append(Field(fname, "bool", is_array=True))
                elif ikind == "string":
                    if items.get("contentEncoding") is not None:
                        raise ViewerRefuses(f"{where}: unsupported contentEncoding for array items")
                    fields.append(Field(fname, "string", is_array=True))
                elif ikind == "number":
                    fields.append(Field(fname, "float64", is_array=True))
                elif ikind == "integer":
                    fields.append(Field(fname, _integer_type(items), is_array=True))
                elif ikind == "object":
                    walk(items, f"{name}.{fname}", path + [fname])
                    fields.append(Field(fname, f"{name}.{fname}", is_array=True, is_complex=True))
                else:
                    raise ViewerRefuses(f"{where}: unsupported type {ikind!r} for array items")
            else:
                raise ViewerRefuses(f"{where}: unsupported type {kind!r}")
        out[name] = fields

    walk(schema, type_name, [])
    return out


# ------------------------------------------------------------------ message paths

NUMERIC = {"float64", "int32", "uint32", "uint8"}
_ID = r"[A-Za-z0-9_-]+"
_TOPIC = re.compile(rf"(?:/{_ID})+/?|{_ID}(?:/{_ID})*")
_PART = re.compile(rf"\.({_ID})(?:\[(-?\d+)\])?")


def resolve_path(path: str, topics: dict[str, tuple[str, dict[str, list[Field]]]]) -> str | None:
    """Why the Plot path ``path`` would plot nothing, or None when it names a numeric field.

    ``topics``: topic → (schema name, its viewer datatypes). The syntax is the viewer's
    ``topic.field[index].field…`` (its message-path grammar without filters, slices,
    quoted names or variables, which this project's layout does not use)."""
    m = _TOPIC.match(path)
    if m is None:
        return f"{path!r}: no topic name in front"
    topic, rest = m.group(0), path[m.end():]
    if topic not in topics:
        return f"{path!r}: topic {topic!r} is not in the recording"
    type_name, datatypes = topics[topic]
    pos, field = 0, None
    while pos < len(rest):
        pm = _PART.match(rest, pos)
        if pm is None:
            return f"{path!r}: cannot read {rest[pos:]!r} as .field or .field[index]"
        pos = pm.end()
        fields = {f.name: f for f in datatypes.get(type_name, []) if not f.is_constant}
        field = fields.get(pm.group(1))
        if field is None:
            return f"{path!r}: {type_name} has no field {pm.group(1)!r}"
        if pm.group(2) is not None and not field.is_array:
            return f"{path!r}: {pm.group(1)} is not an array"
        if pm.group(2) is None and field.is_array:
            return f"{path!r}: {pm.group(1)} is an array; a plotted value needs an index"
        type_name = field.type
    if field is None:
        return f"{path!r}: names a whole message, not a field"
    if field.is_complex or field.type not in NUMERIC:
        return f"{path!r}: {field.name} is a {field.type}, not a number"
    return None


# ------------------------------------------------------------------ the layout

# The 3D panel's config (Lichtblick's RendererConfig): its keys, and those of the parts we set.
THREE_D_KEYS = {"cameraState", "followMode", "followTf", "scene", "transforms", "topics", "layers", "publish",
                "imageMode"}
CAMERA_KEYS = {"distance", "perspective", "phi", "target", "targetOffset", "targetOrientation", "thetaOffset",
               "fovy", "near", "far"}
SCENE_KEYS = {"enableStats", "backgroundColor", "labelScaleFactor", "ignoreColladaUpAxis", "meshUpAxis",
              "mainLightMode", "directionalLightIntensity", "hemisphereLightIntensity", "transforms", "syncCamera",
              "topicsVisible"}
SCENE_TRANSFORMS_KEYS = {"editable", "showLabel", "labelSize", "axisScale", "lineWidth", "lineColor",
                         "enablePreloading", "maxPreloadMessages"}
FRAME_SETTINGS_KEYS = {"visible", "frameLocked", "editable", "xyzOffset", "rpyCoefficient"}
FOLLOW_MODES = {"follow-pose", "follow-position", "follow-none"}
PLOT_PATH_KEYS = {"value", "enabled", "timestampMethod", "label", "color", "showLine", "lineSize"}
TIMESTAMP_METHODS = {"receiveTime", "headerStamp"}
X_AXIS_VALS = {"timestamp", "index", "custom", "currentCustom"}
LEGEND_DISPLAYS = {"floating", "top", "left", "none"}


def _leaves(node: Any) -> list[str]:
    if isinstance(node, str):
        return [node]
    if isinstance(node, dict) and {"first", "second", "direction"} <= set(node):
        return _leaves(node["first"]) + _leaves(node["second"])
    raise ValueError(f"layout node {node!r} is neither a panel id nor a split")


def layout_problems(layout: dict, topics: dict[str, tuple[str, dict[str, list[Field]]]],
                    frames: set[str]) -> list[str]:
    """What in ``layout`` the viewer would read other than meant, against a recording with
    ``topics`` (topic → schema name, viewer datatypes) and coordinate ``frames``."""
    out: list[str] = []
    panels = layout.get("configById")
    if not isinstance(panels, dict):
        return ["no configById"]
    try:
        shown = _leaves(layout.get("layout"))
    except ValueError as exc:
        return [str(exc)]
    out += [f"layout shows {pid!r}, which has no config" for pid in shown if pid not in panels]
    for pid, cfg in panels.items():
        kind = pid.split("!", 1)[0]
        if kind == "3D":
            out += [f"{pid}: {p}" for p in _three_d_problems(cfg, topics, frames)]
        elif kind == "Plot":
            out += [f"{pid}: {p}" for p in _plot_problems(cfg, topics)]
        elif kind == "RosOut":
            if cfg.get("topicToRender") not in topics:
                out.append(f"{pid}: topicToRender {cfg.get('topicToRender')!r} is not in the recording")
            elif topics[cfg["topicToRender"]][0] != "foxglove.Log":
                out.append(f"{pid}: topicToRender is not a foxglove.Log channel")
        else:
            out.append(f"{pid}: a panel type this check does not know")
    return out


def _three_d_problems(cfg: dict, topics: dict, frames: set[str]) -> list[str]:
    out = [f"unknown key {k!r}" for k in sorted(set(cfg) - THREE_D_KEYS)]
    cam = cfg.get("cameraState", {})
    if set(cam) != CAMERA_KEYS:
        out.append(f"cameraState keys {sorted(cam)} are not {sorted(CAMERA_KEYS)}")
    elif not (0 <= cam["phi"] <= 180 and cam["distance"] > 0 and 0 < cam["near"] < cam["far"]):
        out.append("cameraState: phi outside [0, 180]°, or distance/near/far out of order")
    if cfg.get("followMode") not in FOLLOW_MODES:
        out.append(f"followMode {cfg.get('followMode')!r} is not one of {sorted(FOLLOW_MODES)}")
    if cfg.get("followTf") not in frames:
        out.append(f"followTf {cfg.get('followTf')!r} is not a recorded frame")
    scene = cfg.get("scene", {})
    out += [f"scene: unknown key {k!r}" for k in sorted(set(scene) - SCENE_KEYS)]
    st = scene.get("transforms", {})
    out += [f"scene.transforms: unknown key {k!r}" for k in sorted(set(st) - SCENE_TRANSFORMS_KEYS)]
    for key, settings in cfg.get("transforms", {}).items():  # "frame:<name>" → per-frame settings
        if not key.startswith("frame:") or key[len("frame:"):] not in frames:
            out.append(f"transforms[{key!r}]: not 'frame:' and a recorded frame (display settings go under "
                       "scene.transforms)")
        elif not isinstance(settings, dict) or set(settings) - FRAME_SETTINGS_KEYS:
            out.append(f"transforms[{key!r}]: {settings!r} is not per-frame settings")
    for topic, settings in cfg.get("topics", {}).items():
        if topic not in topics:
            out.append(f"topics[{topic!r}]: not in the recording")
        elif not isinstance(settings, dict):
            out.append(f"topics[{topic!r}]: settings are not an object")
    for lid, layer in cfg.get("layers", {}).items():
        if layer.get("frameId") is not None and layer["frameId"] not in frames:
            out.append(f"layers[{lid!r}]: frameId {layer['frameId']!r} is not a recorded frame")
    return out


def _plot_problems(cfg: dict, topics: dict) -> list[str]:
    out = []
    if cfg.get("xAxisVal", "timestamp") not in X_AXIS_VALS:
        out.append(f"xAxisVal {cfg.get('xAxisVal')!r} is not one of {sorted(X_AXIS_VALS)}")
    if cfg.get("legendDisplay", "floating") not in LEGEND_DISPLAYS:
        out.append(f"legendDisplay {cfg.get('legendDisplay')!r} is not one of {sorted(LEGEND_DISPLAYS)}")
    paths = cfg.get("paths")
    if not isinstance(paths, list) or not paths:
        return out + ["no paths"]
    for p in paths:
        if not isinstance(p, dict) or not isinstance(p.get("value"), str):
            out.append(f"path {p!r} has no value")
            continue
        out += [f"path {p['value']!r}: unknown key {k!r}" for k in sorted(set(p) - PLOT_PATH_KEYS)]
        if p.get("timestampMethod") not in TIMESTAMP_METHODS:
            out.append(f"path {p['value']!r}: timestampMethod {p.get('timestampMethod')!r}")
        why = resolve_path(p["value"], topics)
        if why:
            out.append(why)
    return out
