"""ControlReply's strings are bounded by its schema, and the sender keeps to the bounds:
an error text longer than ``maxLength`` is cut by the replying service (with a note of
the cut), so the requester still gets the reason instead of an InvalidMessage."""

from __future__ import annotations

import math

import pytest

from of2 import codec, wire
from of2.bus import Bus, BusConfig, control_reply, cut_to, free_tcp_port
from of2.errors import ControlError, InvalidMessage

from .kit import unique_ns

BOUNDS = {f: codec.schema(wire.CONTROL_REPLY)["properties"][f]["maxLength"] for f in ("op", "service", "error")}


def test_the_bounds_are_those_of_the_event_fields_they_mirror():
    event = codec.schema("Event")["properties"]
    assert BOUNDS == {"op": 32, "service": event["source"]["maxLength"], "error": event["text"]["maxLength"]}
    assert max(len(op) for op in wire.CONTROL_OPS) <= BOUNDS["op"]
    assert max(len(s) for s in wire.SERVICES) <= BOUNDS["service"]


def test_cut_to_known_answers():
    assert cut_to("abc", 3) == "abc"  # at the bound: unchanged
    assert cut_to("", 0) == ""
    text = "".join(chr(ord("a") + i % 26) for i in range(100))
    out = cut_to(text, 60)
    note = " … [cut to 60 of 100 characters]"
    assert out == text[:60 - len(note)] + note and len(out) == 60
    out = cut_to(text, 61)  # one more kept character for one more allowed
    assert out == text[:61 - len(note.replace("60", "61"))] + note.replace("60", "61")
    assert cut_to(text, 10) == text[:10]  # the note does not fit: a plain cut
    assert cut_to(text, 99) == text[:99 - len(" … [cut to 99 of 100 characters]")] + " … [cut to 99 of 100 characters]"


def test_a_long_error_is_cut_by_the_sender_and_passes_the_receiver():
    reason = "ValueError: " + "why " * 3000  # 12,012 characters
    reply = control_reply("sim", "start", error=reason)
    assert reply["ok"] is False and (reply["op"], reply["service"]) == ("start", "sim")
    assert len(reply["error"]) == BOUNDS["error"]
    assert reply["error"].startswith("ValueError: why why")
    assert reply["error"].endswith(f" … [cut to {BOUNDS['error']} of {len(reason)} characters]")
    assert codec.decode(wire.CONTROL_REPLY, codec.encode(reply)) == reply
    # the uncut reason is what the receiver refuses
    with pytest.raises(InvalidMessage, match="error"):
        codec.decode(wire.CONTROL_REPLY, codec.encode({**reply, "error": reason}))


def test_an_error_at_the_bound_is_sent_whole():
    reason = "e" * BOUNDS["error"]
    assert control_reply("recorder", "close", error=reason)["error"] == reason


def test_a_reply_that_would_not_pass_its_schema_becomes_a_refusal_that_says_so():
    reply = control_reply("controller", "status", data={"x": math.nan})
    assert reply["ok"] is False and "non-finite" in reply["error"] and "data" not in reply
    assert codec.decode(wire.CONTROL_REPLY, codec.encode(reply)) == reply
    ok = control_reply("controller", "status", data={"x": 1.5})
    assert ok == {"ok": True, "op": "status", "service": "controller", "data": {"x": 1.5}}


@pytest.fixture(scope="module")
def pair():
    """Two Zenoh sessions on loopback: the one serving ``sim`` control, the requester."""
    ns = unique_ns("reply")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    with Bus(BusConfig(listen=(ep,), namespace=ns)) as client, \
            Bus(BusConfig(connect=(ep,), namespace=ns), source="sim") as server:
        yield server, client


def test_a_long_exception_text_reaches_the_requester_cut(pair):
    """A handler's 10,000-character exception: the requester gets ControlError with the
    text's start and the note of the cut (before the bound, the text went whole and the
    requester could not read the reply; now the receiver refuses such a reply)."""
    server, client = pair
    long_reason = "the start of the reason; " + "x" * 10_000

    def handler(op: str, params: dict) -> dict:
        if op == "start":
            raise ValueError(long_reason)
        return {"answered": op}

    queryable = server.serve_control("sim", handler)
    token = server.declare_alive("sim")  # after the queryable, as Service.start_serving: seen alive = can answer
    try:
        assert not client.wait_alive(["sim"], timeout=30.0)
        assert client.request("sim", "status", timeout=10.0) == {"answered": "status"}
        with pytest.raises(ControlError) as err:
            client.request("sim", "start", timeout=10.0)
        text = str(err.value)
        assert "ValueError: the start of the reason; xxx" in text
        assert text.endswith(f" … [cut to {BOUNDS['error']} of {len(long_reason) + len('ValueError: ')} characters]")
    finally:
        token.undeclare()
        queryable.undeclare()


def test_a_long_event_text_is_cut_not_dropped(pair):
    """Bus.event with a text past Event's maxLength: the event arrives, cut with the note
    (uncut, it would fail its own schema check and be dropped with only a local log line)."""
    import threading

    server, client = pair
    got: list[dict] = []
    arrived = threading.Event()

    def on_event(_key: str, payload: bytes) -> None:
        ev = codec.decode("Event", payload)
        if ev.get("code") == "long_text_test":
            got.append(ev)
            arrived.set()

    sub = client.subscribe(wire.EVENTS, on_event)
    token = server.declare_alive("sim")
    try:
        assert not client.wait_alive(["sim"], timeout=30.0)
        limit = codec.schema("Event")["properties"]["text"]["maxLength"]
        text = "a fault: " + "y" * 9000
        deadline = 0
        while not arrived.is_set() and deadline < 50:  # the subscription may take a moment to reach the publisher
            server.event("warning", text, code="long_text_test")
            arrived.wait(0.2)
            deadline += 1
        assert got, "the long event never arrived"
        assert len(got[0]["text"]) == limit and got[0]["text"].startswith("a fault: yyy")
        assert got[0]["text"].endswith(f" … [cut to {limit} of {len(text)} characters]")
    finally:
        token.undeclare()
        sub.undeclare()
