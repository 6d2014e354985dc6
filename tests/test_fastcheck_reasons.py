"""of2.fastcheck beyond agreement on today's four schemas: the reason each refusal gives
(what the sender of a bad message reads in the rejection event), the bounds at their
exact values, Unsure for values outside the wire domain, agreement with jsonschema on
small schemas that use each supported keyword in ways the stream schemas do not (a oneOf
whose alternatives overlap, open objects, arrays without items), and the refusal of
schemas outside the subset, naming where."""

from __future__ import annotations

import json
import math

import jsonschema
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from of2 import codec, fastcheck

from .messages import EXAMPLES

I64_MAX = 2**63 - 1
JOINTS = ["right_s0", "right_s1", "right_e0", "right_e1", "right_w0", "right_w1", "right_w2"]


def _msg(msg_type: str, **changes) -> dict:
    msg = json.loads(json.dumps(EXAMPLES[msg_type]))
    for k, v in changes.items():
        if v is _DROP:
            msg.pop(k)
        else:
            msg[k] = v
    return msg


_DROP = object()


def _reason(msg_type: str, msg) -> str:
    with pytest.raises(fastcheck.Reject) as err:
        codec._fast_checker(msg_type)(msg)
    return str(err.value)


# (type, changes, the reason): where and why, as the rejection event reports it
REASONS = [
    ("JointState", {"holding": 1}, "holding must be a boolean"),
    ("JointState", {"seq": I64_MAX + 1}, f"seq must be <= {I64_MAX}"),
    ("JointState", {"seq": -1}, "seq must be >= 0"),
    ("JointState", {"seq": 1.5}, "seq must be an integer"),
    ("JointState", {"seq": "1"}, "seq must be an integer"),
    ("JointState", {"seq": math.inf}, "seq: non-finite number (NaN or Inf)"),
    ("JointState", {"t": -0.5}, "t must be >= 0"),
    ("JointState", {"t": None}, "t must be a number"),
    ("JointState", {"mode": 2}, "mode must be one of [1, 3, 4]"),
    ("JointState", {"mode": True}, "mode must be an integer"),
    ("JointState", {"trial_id": "x" * 129}, "trial_id must be at most 128 characters"),
    ("JointState", {"trial_id": 7}, "trial_id must be a string"),
    ("JointState", {"names": ["left_s0"] + JOINTS[1:]}, f"names[] must be one of {sorted(JOINTS)}"),
    ("JointState", {"names": [5] + JOINTS[1:]}, "names[] must be a string"),
    ("JointState", {"names": JOINTS[:6]}, "names must have exactly 7 items, not 6"),
    ("JointState", {"names": "right_s0"}, "names must be an array"),
    ("JointState", {"position": [0.0] * 8}, "position must have exactly 7 items, not 8"),
    ("JointState", {"position": [0.0] * 6 + ["a"]}, "position must hold numbers"),
    ("JointState", {"position": {"a": 1}}, "position must be an array"),
    ("JointState", {"velocity": [0.0] * 6 + [-math.inf]}, "velocity: non-finite number (NaN or Inf)"),
    ("JointState", {"seq": _DROP}, "message must contain 'seq'"),
    ("JointState", {"extra": 1}, "message must not contain 'extra' (additional properties)"),
    ("Reference", {"qd_d": "x"}, "qd_d must be an array"),
    ("Reference", {"qd_d": [0.0] * 6}, "qd_d must have exactly 7 items, not 6"),
    ("Reference", {"qd_d": None}, "qd_d must be an array"),  # not known: the field is left out
    ("ControllerTelemetry", {"controller": "c" * 65}, "controller must be at most 64 characters"),
]


@pytest.mark.parametrize("msg_type, changes, reason", REASONS, ids=lambda v: str(v)[:40])
def test_each_refusal_says_where_and_why(msg_type, changes, reason):
    assert _reason(msg_type, _msg(msg_type, **changes)) == reason


def test_a_message_that_is_not_a_map():
    assert _reason("JointCommand", [1, 2]) == "message must be a map"


@pytest.mark.parametrize("msg_type, changes", [
    ("JointState", {"seq": I64_MAX}), ("JointState", {"seq": 0}), ("JointState", {"t": 0.0}),
    ("JointState", {"trial_id": "x" * 128}), ("JointState", {"trial_id": ""}), ("JointState", {"seq": 3.0}),
    ("JointState", {"holding": True}), ("JointState", {"mode": 4.0}), ("Reference", {"qd_d": _DROP}),
    ("ControllerTelemetry", {"controller": "c" * 64}),
])
def test_values_at_the_bounds_pass(msg_type, changes):
    msg = _msg(msg_type, **changes)
    assert codec._fast_checker(msg_type)(msg) is None
    assert jsonschema.Draft7Validator(codec.schema(msg_type)).is_valid(msg)  # the reference agrees


@pytest.mark.parametrize("field, value", [
    ("holding", np.bool_(True)), ("trial_id", np.str_("t")), ("t", np.float64(0.5)), ("seq", np.int64(3)),
    ("position", np.zeros(7)), ("names", tuple(JOINTS)),
])
def test_a_value_outside_the_wire_domain_is_unsure_naming_its_type(field, value):
    """Not judged, so that of2.codec can use the generic validator for it."""
    with pytest.raises(fastcheck.Unsure) as err:
        codec._fast_checker("JointState")(_msg("JointState", **{field: value}))
    assert str(err.value) == type(value).__name__


@pytest.mark.parametrize("schema, value", [
    ({"type": "null"}, np.float64(1.0)), ({"type": "object"}, np.zeros(3)), ({"type": "array"}, [np.float64(0.5)]),
    ({"type": "array"}, [{"a": np.int64(1)}]), ({"type": "boolean"}, np.bool_(False)),
])
def test_unsure_on_small_schemas(schema, value):
    with pytest.raises(fastcheck.Unsure):
        fastcheck.compile_checker(schema)(value)


def test_unsure_inside_a_number_vector_and_a_string_vector():
    with pytest.raises(fastcheck.Unsure, match="float32"):
        codec._fast_checker("JointCommand")(_msg("JointCommand", command=[np.float32(0.0)] * 7))
    with pytest.raises(fastcheck.Unsure, match="str_"):
        codec._fast_checker("JointCommand")(_msg("JointCommand", names=[np.str_(n) for n in JOINTS]))


# ----------------------------------------------------------------------------- small schemas

SMALL_SCHEMAS = [
    {"type": "boolean"},
    {"type": "null"},
    {"oneOf": [{"type": "number"}, {"type": "integer"}]},  # overlapping: an integer matches both
    {"oneOf": [{"type": "null"}, {"type": "string", "maxLength": 2}, {"type": "boolean"}]},
    {"type": "integer", "minimum": -3, "maximum": 5},
    {"type": "number", "minimum": -0.5, "maximum": 2.5},
    {"type": "number", "enum": [1, 2.5]},
    {"type": "integer", "enum": [0, 7]},
    {"type": "string", "enum": ["a", "bb"], "maxLength": 1},
    {"type": "string", "maxLength": 0},
    {"type": "array", "minItems": 1, "maxItems": 3, "items": {"type": "integer", "maximum": 9}},
    {"type": "array", "minItems": 2},  # no items: anything inside, but finite
    {"type": "array", "items": {"type": "number"}, "maxItems": 2},
    {"type": "object", "properties": {"a": {"type": "number"}, "b": {"type": "array", "items": {"type": "boolean"}}},
     "required": ["a"]},  # open: other keys allowed, their floats finite
    {"type": "object", "properties": {"a": {"type": "object", "properties": {"x": {"type": "null"}},
                                            "additionalProperties": False}}, "additionalProperties": False},
]

_scalars = (st.none() | st.booleans() | st.integers(-10, 10) | st.integers(-2**64, 2**64)
            | st.floats(allow_nan=True, allow_infinity=True) | st.sampled_from([0.0, 1.0, 2.5, 7.0, -3.0, 5.0])
            | st.text(max_size=3) | st.sampled_from(["a", "bb", ""]))
_values = st.recursive(_scalars, lambda kids: st.lists(kids, max_size=4)
                       | st.dictionaries(st.sampled_from(["a", "b", "x", "y"]) | st.text(max_size=2), kids, max_size=3),
                       max_leaves=12)


def _reference_ok(schema: dict, value) -> bool:
    return jsonschema.Draft7Validator(schema).is_valid(value) and codec._all_finite(value)


@pytest.mark.parametrize("schema", SMALL_SCHEMAS, ids=lambda s: json.dumps(s)[:50])
@settings(max_examples=150, deadline=None)
@given(value=_values)
def test_small_schemas_agree_with_jsonschema(schema, value):
    check = fastcheck.compile_checker(schema)
    try:
        check(value)
        fast = True
    except fastcheck.Reject:
        fast = False
    assert fast == _reference_ok(schema, value), value


@pytest.mark.parametrize("schema, value, reason", [
    ({"oneOf": [{"type": "number"}, {"type": "integer"}]}, 3, "message must match exactly one of its 2 alternatives (2 match)"),
    ({"type": "null"}, 0, "message must be null"),
    ({"type": "array", "minItems": 2}, [1], "message must have at least 2 items, not 1"),
    ({"type": "array", "minItems": 1, "maxItems": 3}, [], "message must have 1 to 3 items, not 0"),
    ({"type": "array"}, [[math.nan]], "message: non-finite number (NaN or Inf)"),
    ({"type": "object", "properties": {"a": {"type": "number"}}}, {"a": 1, "z": [math.inf]},
     "message.z: non-finite number (NaN or Inf)"),
    ({"type": "object", "properties": {"a": {"type": "object", "properties": {"x": {"type": "null"}}}}},
     {"a": {"x": 1}}, "a.x must be null"),
    ({"type": "object", "properties": {"a": {"type": "number"}}, "additionalProperties": False}, {"a": 1, 2: 0, "b": 1},
     "message must not contain 'b', 2 (additional properties)"),
    ({"type": "array"}, [{"k": [1.0, {"deep": math.nan}]}], "message: non-finite number (NaN or Inf)"),
    ({"type": "object", "properties": {"a": {"type": "array"}}}, {"a": [{"x": -math.inf}]},
     "a: non-finite number (NaN or Inf)"),
    ({"type": "object", "properties": {"a": {"type": "object"}}}, {"a": 1}, "a must be a map"),
    ({"type": "array", "items": {"type": "number", "minimum": 0}}, [1.0, -1.0], "[] must be >= 0"),
])
def test_reasons_on_small_schemas(schema, value, reason):
    with pytest.raises(fastcheck.Reject) as err:
        fastcheck.compile_checker(schema)(value)
    assert str(err.value) == reason


@pytest.mark.parametrize("schema, reason", [
    ({"type": "string", "pattern": "^a"}, "message: unsupported schema keyword(s) ['pattern']"),
    ({"type": "object", "properties": {"x": {"type": ["number", "null"]}}},
     "x: type ['number', 'null'] is not supported (a single type is required)"),
    ({"type": "object", "properties": {"x": {"oneOf": [{"type": "null"}], "type": "null"}}},
     "x: oneOf beside other keywords"),
    ({"type": "object", "properties": {"x": {"type": "string", "enum": ["a", 1]}}},
     "x: a string enum must list strings only"),
    ({"type": "object", "properties": {"x": {"type": "number", "enum": [1, "a"]}}},
     "x: a numeric enum must list numbers only"),
    ({"type": "object", "properties": {"x": {"type": "number", "enum": [1, True]}}},
     "x: a numeric enum must list numbers only"),
    ({"type": "array", "items": [{"type": "number"}]}, "message: tuple-form items are not supported"),
    ({"type": "object", "additionalProperties": {"type": "number"}},
     "message: additionalProperties must be true or false"),
    ({"type": "object", "properties": {"x": {"type": "boolean", "maximum": 1}}},
     "x: keyword(s) ['maximum'] not supported with type 'boolean'"),
    ({"type": "object", "properties": {"x": {"type": "null", "enum": [None]}}},
     "x: keyword(s) ['enum'] not supported with type 'null'"),
    ({"type": "array", "items": {"type": "string", "minimum": 0}},
     "[]: keyword(s) ['minimum'] not supported with type 'string'"),
    ({"type": "object", "properties": {"x": {"type": "integer", "maxLength": 3}}},
     "x: keyword(s) ['maxLength'] not supported with type 'integer'"),
    ({"type": "object", "properties": {"x": {"type": "array", "maximum": 3}}},
     "x: keyword(s) ['maximum'] not supported with type 'array'"),
    ({"type": "object", "properties": {"x": {"type": "object", "items": {}}}},
     "x: keyword(s) ['items'] not supported with type 'object'"),
    ({"type": "object", "properties": {"x": {"type": "string", "pattern": "a"}}},
     "x: unsupported schema keyword(s) ['pattern']"),
    ({"type": "object", "properties": {"x": {"oneOf": [{"type": "null"}, {"type": "string", "pattern": "a"}]}}},
     "x: unsupported schema keyword(s) ['pattern']"),  # inside an alternative: still named by its field
])
def test_schemas_outside_the_subset_are_refused_naming_where(schema, reason):
    with pytest.raises(fastcheck.Unsupported) as err:
        fastcheck.compile_checker(schema)
    assert str(err.value) == reason


def test_annotations_are_accepted_everywhere():
    titled = fastcheck.compile_checker({"oneOf": [{"type": "null"}, {"type": "integer"}], "title": "t", "description": "d"})
    assert titled(None) is None and titled(3) is None
    schema = {"type": "object", "title": "T", "description": "d", "$id": "x", "$schema": "y",
              "properties": {"n": {"type": "number", "description": "m", "default": 1, "examples": [1]},
                             "v": {"type": "array", "items": {"type": "number", "description": "rad"}},
                             "b": {"type": "boolean", "title": "flag"},
                             "o": {"oneOf": [{"type": "null"}, {"type": "integer"}], "description": "opt"}}}
    check = fastcheck.compile_checker(schema)
    assert check({"n": 1.5, "v": [1, 2.0], "b": False, "o": None}) is None
    with pytest.raises(fastcheck.Reject, match=r"^v must hold numbers$"):
        check({"v": [True]})
