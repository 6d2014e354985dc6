"""of2.fastcheck accepts exactly what the JSON Schema (jsonschema, draft 7) plus the
finiteness rule accept, for every loop-rate message type.

Three kinds of generated input, all passed through msgpack first so that they are
exactly what the bus can deliver: valid messages built from the schema (with
integral floats, ints in float arrays, optional keys present or not), valid
messages with one mutation (a field replaced by any value, deleted, an extra key,
a NaN/Inf, an array made longer or shorter, a bool for a number, bytes keys), and
arbitrary msgpack values.
"""

from __future__ import annotations

import math
import os

import jsonschema
import msgpack
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from of2 import codec, fastcheck
from of2.errors import InvalidMessage

from tests.kit import EXAMPLES

TYPES = codec.FAST_TYPES

# Under mutation testing only (mutmut sets MUTANT_UNDER_TEST) the agreement tests below draw
# a tenth of their examples: every surviving mutant runs all of them, which at full size took
# minutes a mutant on the shared machine (docs/testing.md, "Mutation testing").
_SCALE = 10 if os.environ.get("MUTANT_UNDER_TEST") else 1

_scalars = (st.none() | st.booleans() | st.integers(-2**63, 2**64 - 1)
            | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=6) | st.binary(max_size=4)
            | st.sampled_from([0, 1, 3, 4, 7, 1.0, 3.0, -0.0, 0.0, 2**63 - 1, 2**63, 9.3e18, "of2", "pid",
                               "right_s0", "right_w2", "info", True, False]))
_any = st.recursive(_scalars, lambda kids: st.lists(kids, max_size=8)
                    | st.dictionaries(st.text(max_size=6) | st.binary(max_size=3), kids, max_size=6),
                    max_leaves=25)


def _reference_ok(msg_type: str, value) -> bool:
    schema = codec.schema(msg_type)
    return jsonschema.Draft7Validator(schema).is_valid(value) and codec._all_finite(value)


def _fast_ok(msg_type: str, value) -> bool:
    check = codec._fast_checker(msg_type)
    assert check is not None, f"{msg_type} should compile to a fast checker"
    try:
        check(value)
    except fastcheck.Reject:
        return False
    return True


def _wire(value):
    """What the receiving side decodes from ``value`` (bytes keys survive, as msgpack allows)."""
    return msgpack.unpackb(msgpack.packb(value, use_bin_type=True), raw=False, strict_map_key=False)


def _from_schema(s: dict) -> st.SearchStrategy:
    """Valid values of a (sub)schema of the fast subset."""
    if "oneOf" in s:
        return st.one_of([_from_schema(x) for x in s["oneOf"]])
    t = s["type"]
    if t == "object":
        props = s.get("properties", {})
        req = set(s.get("required", ()))
        return st.fixed_dictionaries({k: _from_schema(v) for k, v in props.items() if k in req},
                                     optional={k: _from_schema(v) for k, v in props.items() if k not in req})
    if t == "array":
        return st.lists(_from_schema(s["items"]), min_size=s.get("minItems", 0), max_size=s.get("maxItems", 8))
    if t == "string":
        if "enum" in s:
            return st.sampled_from(s["enum"])
        return st.text(max_size=min(s.get("maxLength", 20), 20)) | st.text(min_size=s.get("maxLength", 20),
                                                                            max_size=s.get("maxLength", 20))
    if t == "integer":
        if "enum" in s:
            return st.sampled_from(s["enum"]).flatmap(lambda e: st.sampled_from([e, float(e)]))
        lo, hi = s.get("minimum", -2**63), s.get("maximum", 2**64 - 1)
        return st.integers(lo, hi) | st.integers(lo, min(hi, 2**53)).map(float)
    if t == "number":
        lo = s.get("minimum")
        return (st.floats(min_value=lo, allow_nan=False, allow_infinity=False)
                | st.integers(min_value=0 if lo is not None else -2**63, max_value=2**63 - 1))
    if t == "boolean":
        return st.booleans()
    if t == "null":
        return st.none()
    raise AssertionError(t)


def _mutations(msg_type: str) -> st.SearchStrategy:
    schema = codec.schema(msg_type)
    keys = sorted(schema["properties"])

    @st.composite
    def mutated(draw):
        msg = dict(draw(_from_schema(schema)))
        how = draw(st.sampled_from(["replace", "delete", "extra", "nonfinite", "resize", "bool", "bytes_key",
                                    "element"]))
        key = draw(st.sampled_from(keys))
        if how == "replace":
            msg[key] = draw(_any)
        elif how == "delete":
            msg.pop(key, None)
        elif how == "extra":
            msg[draw(st.text(max_size=6))] = draw(_any)
        elif how == "nonfinite":
            bad = draw(st.sampled_from([math.nan, math.inf, -math.inf]))
            v = msg.get(key)
            if isinstance(v, list) and v:
                v = list(v)
                v[draw(st.integers(0, len(v) - 1))] = bad
                msg[key] = v
            else:
                msg[key] = bad
        elif how == "resize":
            v = msg.get(key)
            if isinstance(v, list):
                msg[key] = v[:-1] if v and draw(st.booleans()) else v + [draw(_scalars)]
        elif how == "bool":
            msg[key] = draw(st.booleans())
        elif how == "bytes_key":
            if key in msg:
                msg[key.encode()] = msg.pop(key)
        elif how == "element":
            v = msg.get(key)
            if isinstance(v, list) and v:
                v = list(v)
                v[draw(st.integers(0, len(v) - 1))] = draw(_scalars)
                msg[key] = v
        return msg

    return mutated()


@pytest.mark.parametrize("msg_type", TYPES)
def test_every_fast_type_compiles(msg_type):
    assert codec._fast_checker(msg_type) is not None
    assert _fast_ok(msg_type, _wire(EXAMPLES[msg_type]))


@pytest.mark.parametrize("msg_type", TYPES)
@settings(max_examples=200 // _SCALE, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_valid_messages_agree(msg_type, data):
    value = _wire(data.draw(_from_schema(codec.schema(msg_type))))
    assert _fast_ok(msg_type, value) == _reference_ok(msg_type, value)
    assert _reference_ok(msg_type, value)  # the generator is right: these are all valid


@pytest.mark.parametrize("msg_type", TYPES)
@settings(max_examples=600 // _SCALE, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_mutated_messages_agree(msg_type, data):
    value = _wire(data.draw(_mutations(msg_type)))
    assert _fast_ok(msg_type, value) == _reference_ok(msg_type, value), value


@pytest.mark.parametrize("msg_type", TYPES)
@settings(max_examples=400 // _SCALE, deadline=None)
@given(value=_any)
def test_arbitrary_values_agree(msg_type, value):
    value = _wire(value)
    assert _fast_ok(msg_type, value) == _reference_ok(msg_type, value), value


def test_decode_uses_it_and_names_the_field():
    msg = dict(EXAMPLES["JointState"], velocity=[0.0] * 6 + [math.inf])
    with pytest.raises(InvalidMessage, match="velocity.*non-finite"):
        codec.decode("JointState", codec.encode(msg))


def test_values_outside_the_wire_domain_fall_back_to_the_generic_validator():
    import numpy as np

    msg = dict(EXAMPLES["JointCommand"], command=[np.float64(0.5)] * 7)
    with pytest.raises(fastcheck.Unsure):
        codec._fast_checker("JointCommand")(msg)
    assert codec.validate("JointCommand", msg) is msg  # the generic path accepts float subclasses


def test_unsupported_schema_keywords_are_refused():
    with pytest.raises(fastcheck.Unsupported):
        fastcheck.compile_checker({"type": "string", "pattern": "^a"})
    with pytest.raises(fastcheck.Unsupported):
        fastcheck.compile_checker({"type": "object", "properties": {"x": {"type": ["number", "null"]}}})
