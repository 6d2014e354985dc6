"""of2.codec edges the schema round trips do not reach: the size limits at their exact
bounds, the finiteness walk of the generic path, map keys, binary values, the JSON
writer and its fallback, the schemas folder override. Known answers throughout."""

from __future__ import annotations

import json
import math

import msgpack
import numpy as np
import pytest

from of2 import codec, wire
from of2.errors import InvalidMessage

from tests.kit import EXAMPLES


def _event(**extra) -> dict:
    return {"level": "info", "source": "test", "text": "hello", "t_wall": 1.5, **extra}


def _event_of_size(n_bytes: int) -> bytes:
    """An encoded, schema-valid Event of exactly ``n_bytes`` bytes (padding in ``data``)."""
    for pad in range(n_bytes, 0, -1):
        payload = codec.encode(_event(data={"pad": "x" * pad}))
        if len(payload) == n_bytes:
            return payload
        if len(payload) < n_bytes:
            break
    raise AssertionError(f"no padding gives {n_bytes} bytes")


def test_a_payload_at_the_limit_is_read_and_one_byte_more_is_refused_unread():
    at = _event_of_size(wire.MAX_PAYLOAD_BYTES)
    assert codec.decode("Event", at)["data"]["pad"].startswith("xxx")
    over = _event_of_size(wire.MAX_PAYLOAD_BYTES + 1)
    with pytest.raises(InvalidMessage) as err:
        codec.decode("Event", over)
    assert err.value.msg_type == "Event"
    assert err.value.reason == f"payload of {wire.MAX_PAYLOAD_BYTES + 1} bytes exceeds the {wire.MAX_PAYLOAD_BYTES}-byte limit"


def test_control_messages_have_the_larger_limit():
    """A sampled trajectory in a configure request (here 100,000 floats, ~900 kB) is read;
    the same bytes as a stream message are refused for size."""
    req = {"op": "configure", "params": {"trajectory": [0.25] * 100_000}}
    payload = codec.encode(req)
    assert wire.MAX_PAYLOAD_BYTES < len(payload) < wire.MAX_CONTROL_PAYLOAD_BYTES
    assert codec.decode(wire.CONTROL_REQUEST, payload) == req
    rep = {"ok": True, "op": "configure", "service": "controller", "data": {"trajectory": [0.25] * 100_000}}
    assert codec.decode(wire.CONTROL_REPLY, codec.encode(rep)) == rep
    with pytest.raises(InvalidMessage, match="exceeds"):
        codec.decode("Event", codec.encode(_event(data=req)))


@pytest.mark.parametrize("bad", [
    {"t_wall": math.nan}, {"t_wall": math.inf}, {"data": {"nested": [1.0, -math.inf]}}, {"t": math.nan},
])
def test_the_generic_path_refuses_non_finite_numbers(bad):
    """Event is not a loop-rate type: fastjsonschema lets NaN through as a number, the
    finiteness walk must refuse it, naming the type."""
    assert "Event" not in codec.FAST_TYPES
    with pytest.raises(InvalidMessage) as err:
        codec.decode("Event", codec.encode(_event(**bad)))
    assert err.value.msg_type == "Event"
    assert err.value.reason == "non-finite number (NaN or Inf)"


def test_the_generic_path_names_the_type_of_a_schema_failure():
    with pytest.raises(InvalidMessage) as err:
        codec.validate("Event", _event(level="loud"))
    assert err.value.msg_type == "Event" and "level" in err.value.reason


def test_a_map_with_a_non_string_key_is_refused_as_msgpack():
    """Inside ``data`` (an open object) an integer key would pass the schema and then break
    the JSON writer of the recorder: msgpack's strict map keys refuse it on arrival."""
    payload = msgpack.packb({"level": "info", "source": "t", "text": "x", "t_wall": 1.0, "data": {1: "one"}})
    with pytest.raises(InvalidMessage, match="not valid msgpack"):
        codec.decode("Event", payload)


def test_binary_values_stay_binary_and_are_refused_where_a_string_is_due():
    """encode keeps bytes as msgpack bin (never as a str a receiver would take for text)."""
    assert msgpack.unpackb(codec.encode({"b": b"\x00\xff"}), raw=False) == {"b": b"\x00\xff"}
    msg = dict(EXAMPLES["Event"], source=b"sim")
    with pytest.raises(InvalidMessage, match="source"):
        codec.decode("Event", codec.encode(msg))


def test_to_json_writes_numpy_scalars_as_numbers():
    assert codec.to_json({"x": np.float64(0.5), "n": np.int64(3)}) == b'{"x":0.5,"n":3}'


@pytest.mark.parametrize("msg_type", ["JointState", "Event", "ControlReply"])
def test_the_json_fallback_writes_the_same_bytes(monkeypatch, msg_type):
    msg = EXAMPLES[msg_type]
    fast = codec.to_json(msg)
    monkeypatch.setattr(codec, "_orjson", None)
    assert codec.to_json(msg) == fast
    assert json.loads(fast) == msg
    with pytest.raises(ValueError):  # the fallback refuses NaN (allow_nan=False)
        codec.to_json({"x": math.nan})


def test_the_schemas_folder_can_be_moved(monkeypatch, tmp_path):
    monkeypatch.delenv("OF2_SCHEMAS_DIR", raising=False)
    assert codec.schemas_dir() == codec._REPO_SCHEMAS
    assert (codec.schemas_dir() / "JointState.json").is_file()
    monkeypatch.setenv("OF2_SCHEMAS_DIR", str(tmp_path))
    assert codec.schemas_dir() == tmp_path
    monkeypatch.setenv("OF2_SCHEMAS_DIR", "")  # set but empty: the default
    assert codec.schemas_dir() == codec._REPO_SCHEMAS
