"""Every message type round-trips through the codec and matches its schema;
bad payloads are rejected with a reason, never half-decoded."""

from __future__ import annotations

import json
import math

import jsonschema
import msgpack
import pytest
from hypothesis import given, settings, strategies as st

from of2 import codec, wire
from of2.errors import InvalidMessage

from tests.kit import EXAMPLES


@pytest.mark.parametrize("msg_type", wire.ALL_MESSAGE_TYPES)
def test_round_trip_and_schema(msg_type):
    msg = EXAMPLES[msg_type]
    schema = codec.schema(msg_type)
    jsonschema.Draft7Validator.check_schema(schema)
    jsonschema.validate(msg, schema)  # the reference validator agrees with the example
    assert codec.decode(msg_type, codec.encode(msg)) == msg
    # JSON (the MCAP encoding) round-trips float64 exactly
    assert json.loads(codec.to_json(msg)) == msg


def test_every_stream_key_has_a_schema_file():
    for suffix, msg_type in wire.MESSAGE_TYPE.items():
        assert (codec.schemas_dir() / f"{msg_type}.json").is_file(), suffix


@pytest.mark.parametrize("mutate, reason", [
    (lambda m: m.update(position=[0.0] * 6), "position"),
    (lambda m: m.update(position=[0.0] * 6 + [math.nan]), "non-finite"),
    (lambda m: m.update(effort=[math.inf] * 7), "non-finite"),
    (lambda m: m.update(mode=2), "mode"),
    (lambda m: m.update(seq=-1), "seq"),
    (lambda m: m.update(seq="1"), "seq"),
    (lambda m: m.pop("names"), "names"),
    (lambda m: m.update(names=["a"] * 7), "names"),
    (lambda m: m.update(extra=1), "must not contain"),
])
def test_joint_state_rejections(mutate, reason):
    msg = json.loads(json.dumps(EXAMPLES["JointState"]))
    mutate(msg)
    with pytest.raises(InvalidMessage) as err:
        codec.decode("JointState", codec.encode(msg))
    assert err.value.msg_type == "JointState"
    assert reason in str(err.value)


def test_garbage_and_oversize_are_rejected():
    with pytest.raises(InvalidMessage, match="msgpack"):
        codec.decode("JointCommand", b"\xc1\xff\x00garbage")
    with pytest.raises(InvalidMessage, match="exceeds"):
        codec.decode("JointCommand", b"\x00" * (wire.MAX_PAYLOAD_BYTES + 1))
    with pytest.raises(InvalidMessage):
        codec.decode("JointCommand", msgpack.packb([1, 2, 3]))


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-2**63, 2**63 - 1) | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=8) | st.dictionaries(st.text(max_size=8), kids, max_size=8),
    max_leaves=30)


@settings(max_examples=300, deadline=None)
@given(msg_type=st.sampled_from(wire.ALL_MESSAGE_TYPES), value=_json_values)
def test_decode_never_lets_an_invalid_message_through(msg_type, value):
    """Any msgpack value either decodes to a schema-valid, all-finite message or raises InvalidMessage."""
    try:
        out = codec.decode(msg_type, msgpack.packb(value))
    except InvalidMessage:
        return
    jsonschema.validate(out, codec.schema(msg_type))
    assert json.loads(codec.to_json(out)) == out  # allow_nan=False proves finiteness


@settings(max_examples=200, deadline=None)
@given(data=st.binary(max_size=256))
def test_random_bytes_never_crash(data):
    """Random bytes are refused with InvalidMessage (any other exception fails the test),
    or are, rarely, a valid JointState that the reference validator accepts."""
    try:
        out = codec.decode("JointState", data)
    except InvalidMessage as exc:
        assert exc.msg_type == "JointState" and str(exc)
        return
    jsonschema.validate(out, codec.schema("JointState"))


def _string_fields(schema: dict, path: tuple = ()) -> list[tuple[tuple, dict]]:
    """(path, sub-schema) of every string-typed field, nested properties and items included."""
    out = []
    types = schema.get("type")
    if types == "string" or (isinstance(types, list) and "string" in types):
        out.append((path, schema))
    for name, sub in schema.get("properties", {}).items():
        out += _string_fields(sub, path + (name,))
    if isinstance(schema.get("items"), dict):
        out += _string_fields(schema["items"], path + (0,))
    return out


LENGTH_CASES = [(t, path, sub["maxLength"]) for t in wire.ALL_MESSAGE_TYPES
                for path, sub in _string_fields(codec.schema(t)) if "maxLength" in sub]


def test_every_string_field_is_bounded():
    """No string field without maxLength or enum: ControlReply's op, service and error
    included (the sender cuts an error text to its bound, of2.bus.control_reply)."""
    unbounded = [(t, path) for t in wire.ALL_MESSAGE_TYPES for path, sub in _string_fields(codec.schema(t))
                 if "maxLength" not in sub and "enum" not in sub]
    assert unbounded == []
    # every trial_id (7 types), Event source, text, code, ControllerTelemetry controller,
    # ControlReply op, service, error (14 today)
    assert {(t, p) for t, p, _ in LENGTH_CASES} >= {(t, ("trial_id",)) for t in wire.ALL_MESSAGE_TYPES
                                                    if "trial_id" in codec.schema(t)["properties"]}
    assert {("ControlReply", (f,)) for f in ("op", "service", "error")} <= {(t, p) for t, p, _ in LENGTH_CASES}
    assert len(LENGTH_CASES) >= 14


@pytest.mark.parametrize("msg_type, path, max_len", LENGTH_CASES, ids=lambda v: str(v))
def test_max_length_is_enforced(msg_type, path, max_len):
    """A string at its maxLength passes; one character more is refused, naming the field
    (through codec.decode, i.e. of2.fastcheck for the loop-rate types)."""
    msg = json.loads(json.dumps(EXAMPLES[msg_type]))
    *outer, name = path  # a top-level field, or one inside an array's first item (ControllerOutput's samples)
    holder = msg
    for step in outer:
        holder = holder[step]

    def decoded():
        out = codec.decode(msg_type, codec.encode(msg))
        for step in outer:
            out = out[step]
        return out[name]

    holder[name] = "x" * max_len
    assert decoded() == "x" * max_len
    holder[name] = "x" * (max_len + 1)
    with pytest.raises(InvalidMessage, match=name):
        decoded()
    holder[name] = "x" * 5000  # a 5,000-character trial_id
    with pytest.raises(InvalidMessage):
        codec.validate(msg_type, msg)
