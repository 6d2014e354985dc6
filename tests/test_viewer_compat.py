"""Recordings and the layout as a Foxglove-compatible viewer reads them (no browser): every
schema the recorder writes through the viewer's JSON-Schema rules, the layout through the
panel configs the viewer reads, and no channel without messages (tests/viewer_rules.py
says which rules; scripts/viewer-check.sh runs the real viewer)."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from of2 import codec, wire
from services.recorder import foxglove as fx
from services.recorder.writer import TrialWriter
from tests.kit import ARM_MJCF, event, synthetic_stream
from tests.viewer_rules import Field, ViewerRefuses, layout_problems, resolve_path, viewer_datatypes

REPO = Path(__file__).resolve().parents[1]
LAYOUT = REPO / "docs" / "foxglove-layout.json"
BUS_TYPES = sorted(set(wire.MESSAGE_TYPE.values()))
FOXGLOVE_TYPES = sorted(set(fx.FOXGLOVE_TYPES.values()))


# ------------------------------------------------------------------ the rules themselves

_NUM7 = {"type": "array", "items": {"type": "number"}, "minItems": 7, "maxItems": 7}


@pytest.mark.parametrize("prop, why", [
    ({"oneOf": [{"type": "null"}, _NUM7]}, "oneOf alternatives must have number values"),
    ({"oneOf": [{"const": 1}, {"const": "two"}]}, "oneOf alternatives must have number values"),
    ({"type": "null"}, "unsupported type 'null'"),
    ({"type": ["number", "null"]}, "unsupported type ['number', 'null']"),
    ({"description": "no type"}, "unsupported type None"),
    ({"type": "array"}, "an array needs one items schema"),
    ({"type": "array", "items": [{"type": "number"}]}, "an array needs one items schema"),
    ({"type": "array", "items": {"type": "array", "items": {"type": "number"}}}, "unsupported type 'array'"),
    ({"type": "string", "contentEncoding": "base16"}, "unsupported contentEncoding"),
    ({"type": "object", "properties": {"y": {"type": "null"}}}, "x.y: unsupported type 'null'"),
])
def test_the_viewer_rules_refuse_what_its_parser_refuses(prop, why):
    with pytest.raises(ViewerRefuses, match=why.replace("[", r"\[").replace("]", r"\]")):
        viewer_datatypes({"type": "object", "properties": {"x": prop}}, "T")


def test_the_viewer_rules_accept_and_type_what_its_parser_accepts():
    types = viewer_datatypes({"type": "object", "properties": {
        "a": {"type": "integer", "minimum": 0}, "b": {"type": "integer"}, "c": _NUM7,
        "d": {"oneOf": [{"title": "LOW", "const": 0}, {"title": "HIGH", "const": 1}]},
        "e": {"type": "string", "contentEncoding": "base64"},
        "f": {"type": "array", "items": {"type": "object", "properties": {"g": {"type": "boolean"}}}},
    }}, "T")
    assert types["T"] == [Field("a", "uint32"), Field("b", "int32"), Field("c", "float64", is_array=True),
                          Field("LOW", "uint32", is_constant=True), Field("HIGH", "uint32", is_constant=True),
                          Field("d", "uint32"), Field("e", "uint8", is_array=True),
                          Field("f", "T.f", is_array=True, is_complex=True)]
    assert types["T.f"] == [Field("g", "bool")]
    with pytest.raises(ViewerRefuses, match="expected \"type\": \"object\""):
        viewer_datatypes({"type": ["object"]}, "T")


def test_message_paths_resolve_to_numbers_only():
    topics = {"of2/x": ("X", viewer_datatypes({"type": "object", "properties": {
        "v": _NUM7, "s": {"type": "string"}, "n": {"type": "number"},
        "o": {"type": "object", "properties": {"w": _NUM7}}}}, "X"))}
    assert resolve_path("of2/x.v[3]", topics) is None
    assert resolve_path("of2/x.n", topics) is None
    assert resolve_path("of2/x.o.w[0]", topics) is None
    for bad, why in (("of2/y.v[3]", "not in the recording"), ("of2/x.q[3]", "no field 'q'"),
                     ("of2/x.n[0]", "not an array"), ("of2/x.v", "needs an index"),
                     ("of2/x.s", "not a number"), ("of2/x", "whole message"), ("of2/x.v[3]x", "cannot read")):
        assert why in resolve_path(bad, topics), bad


# ------------------------------------------------------------------ every schema we write

@pytest.mark.parametrize("name", BUS_TYPES)
def test_every_bus_schema_is_one_the_viewer_parses(name):
    types = viewer_datatypes(codec.schema(name), name)
    assert [f.name for f in types[name]] == list(codec.schema(name)["properties"])  # every field visible


@pytest.mark.parametrize("name", FOXGLOVE_TYPES)
def test_every_derived_foxglove_schema_is_one_the_viewer_parses(name):
    viewer_datatypes(fx.json_schema(name), name)


def _recording(n: int = 300) -> io.BytesIO:
    buf = io.BytesIO()
    w = TrialWriter(buf, "of2", 1_700_000_000_000_000_000, {"spec": {"payload_kg": 0.0}}, model_mjcf=ARM_MJCF)
    for i, (suffix, msg) in enumerate(synthetic_stream(n)):
        w.write(suffix, msg)
        if i == 10:
            w.write(wire.EVENTS, event("started", t=msg["t"]))
    w.finish({})
    buf.seek(0)
    return buf


def _viewer_topics(buf) -> tuple[dict, set[str]]:
    """topic → (schema name, viewer datatypes), and every frame the transforms name."""
    reader = make_reader(buf)
    summary = reader.get_summary()
    topics = {}
    for ch in summary.channels.values():
        sch = summary.schemas[ch.schema_id]
        assert (sch.encoding, ch.message_encoding) == ("jsonschema", "json")
        topics[ch.topic] = (sch.name, viewer_datatypes(json.loads(sch.data), sch.name))
    frames = {fx.WORLD_FRAME}
    for _s, ch, m in reader.iter_messages(topics=[t for t, (name, _) in topics.items()
                                                  if name == "foxglove.FrameTransforms"]):
        for tr in json.loads(m.data)["transforms"]:
            frames |= {tr["parent_frame_id"], tr["child_frame_id"]}
    return topics, frames


def test_a_recordings_schemas_are_all_viewer_parseable_and_all_checked_here():
    topics, frames = _viewer_topics(_recording())
    names = {name for name, _ in topics.values()}
    assert names <= set(BUS_TYPES) | set(FOXGLOVE_TYPES)
    assert {"torso", "right_hand"} <= frames


def test_no_channel_is_written_without_a_message():
    """A viewer lists every channel as a topic: one that never gets a message is a blank
    topic. A tracking trial has no contacts or robot efforts, so no such channels."""
    summary = make_reader(_recording()).get_summary()
    counts = summary.statistics.channel_message_counts
    empty = sorted(ch.topic for cid, ch in summary.channels.items() if counts.get(cid, 0) == 0)
    assert empty == []
    topics = {ch.topic for ch in summary.channels.values()}
    assert wire.key("of2", wire.CONTACTS) not in topics and wire.key("of2", wire.ROBOT_EFFORTS) not in topics
    assert wire.key("of2", wire.REFERENCE) in topics


# ------------------------------------------------------------------ the layout

def test_the_layout_reads_as_meant_in_the_viewer():
    topics, frames = _viewer_topics(_recording())
    layout = json.loads(LAYOUT.read_text())
    assert layout_problems(layout, topics, frames) == []
    three_d = next(cfg for pid, cfg in layout["configById"].items() if pid.startswith("3D!"))
    shown = three_d["scene"]["transforms"]
    assert shown["showLabel"] is False  # no frame-name labels over the arm
    # preloaded transforms: the 3D view is right after a seek, and the viewer raises no alert for them
    assert shown["enablePreloading"] is True
    plotted = {p["value"] for cfg in layout["configById"].values() for p in cfg.get("paths", [])}
    assert wire.key("of2", wire.REFERENCE) + ".q_d[3]" in plotted


def test_the_layout_check_catches_display_settings_in_the_per_frame_map():
    topics, frames = _viewer_topics(_recording())
    layout = json.loads(LAYOUT.read_text())
    pid = next(p for p in layout["configById"] if p.startswith("3D!"))
    layout["configById"][pid]["transforms"] = {"showLabel": False, "axisScale": 0.5}
    layout["configById"][pid]["scene"]["transforms"]["axisScal"] = 1
    problems = layout_problems(layout, topics, frames)
    assert any("transforms['showLabel']: not 'frame:' and a recorded frame" in p for p in problems)
    layout["configById"][pid]["transforms"] = {"table": {"visible": False}, "frame:tabel": {"visible": False}}
    problems = layout_problems(layout, topics, frames)
    assert sum("not 'frame:' and a recorded frame" in p for p in problems) == 2
    assert any("scene.transforms: unknown key 'axisScal'" in p for p in problems)
