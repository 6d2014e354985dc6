"""Bad input on every boundary, sent over real Zenoh to running service processes.

Each key a service listens on gets a Hypothesis barrage of payloads that must be refused
(garbage bytes, msgpack of the wrong shape, valid messages with one field broken: wrong
type, wrong joint count, unknown mode, NaN/Inf, extra or missing keys, joints out of
order, binary values; and payloads over the size limit). Every one must be counted in
the receiving service's ``rejected`` counter (op ``status``) and reported on ``events``;
no service may crash or apply any of it. Afterwards every service still answers and a
normal trial still runs clean. Sequence numbers out of order or repeated are refused by
sim and controller, and counted as duplicates/gaps in the recording, which makes
``of2 trial`` fail loudly.
"""

from __future__ import annotations

import math
import threading

import msgpack
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from of2 import codec, wire
from of2.bus import Bus
from of2tools.cli import app
from of2.errors import InvalidMessage
from of2tools.run.trial import TrialSpec, find_problems, run_trial

from tests.kit import EXAMPLES, NAMES, joint_command, joint_state
from .kit import FakeController, read_recording, start_sim_trial, unique_ns, wait_for, wait_sim_done

pytestmark = pytest.mark.integration

EXAMPLES_PER_KEY = 60
BARRAGE = settings(max_examples=EXAMPLES_PER_KEY, deadline=None, database=None, derandomize=True,
                   suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])

# (key, message type, receivers) for every stream a service subscribes to
STREAMS = [
    (wire.JOINT_COMMAND, "JointCommand", ("sim", "recorder")),  # the recorder records every key
    (wire.JOINT_STATES, "JointState", ("controller", "recorder")),
    (wire.REFERENCE, "Reference", ("recorder",)),
    (wire.TELEMETRY, "ControllerTelemetry", ("recorder",)),  # as a wire-version-1 controller sends them
    (wire.CONTROLLER_OUTPUT, "ControllerOutput", ("recorder",)),
    (wire.EVENTS, "Event", ("recorder",)),
    (wire.CONTACTS, "ContactState", ("recorder",)),
]
TOTALS: dict[tuple[str, str], int] = {}  # (service, key) -> payloads sent that it had to refuse


@pytest.fixture(scope="module")
def rig(stack):
    """The module's service stack (conftest.py), under the name these tests use."""
    return stack


# ----------------------------------------------------------------------------- payloads

json_leaf = st.one_of(st.none(), st.booleans(), st.integers(min_value=-2**63, max_value=2**64 - 1),
                      st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8), st.binary(max_size=8))
any_value = st.recursive(json_leaf, lambda kids: st.one_of(st.lists(kids, max_size=8),
                                                           st.dictionaries(st.text(max_size=6), kids, max_size=4)),
                         max_leaves=20)
bad_field_value = st.one_of(
    any_value,
    st.sampled_from([math.nan, math.inf, -math.inf]),
    st.lists(st.floats(allow_nan=False, allow_infinity=False, width=32), min_size=0, max_size=12),  # joint counts
    st.lists(st.sampled_from([0.0, math.nan, math.inf]), min_size=7, max_size=7),  # 7 values, one not finite
    st.sampled_from([0, 2, 5, -1, 3.0, "3", True]),  # modes that are not 1, 3 or 4 (or not ints)
)


@st.composite
def broken_message(draw, msg_type: str):
    """A valid example with one thing broken: a field replaced, dropped, or one added."""
    msg = dict(EXAMPLES[msg_type])
    field = draw(st.sampled_from(sorted(msg)))
    how = draw(st.sampled_from(["replace", "replace", "replace", "drop", "extra", "names"]))
    if how == "replace":
        msg[field] = draw(bad_field_value)
    elif how == "drop":
        del msg[field]
    elif how == "extra":
        msg[draw(st.text(min_size=1, max_size=8).filter(lambda k: k not in msg))] = draw(any_value)
    elif "names" in msg:
        msg["names"] = draw(st.permutations(NAMES).filter(lambda p: list(p) != NAMES))
    else:
        msg[field] = draw(bad_field_value)
    return msgpack.packb(msg, use_bin_type=True)


def bad_payloads(msg_type: str):
    return st.one_of(
        st.binary(max_size=64),  # garbage, truncated msgpack, bare scalars
        any_value.map(lambda v: msgpack.packb(v, use_bin_type=True)),  # msgpack of the wrong shape
        broken_message(msg_type),
        broken_message(msg_type),
    )


def oversized(msg_type: str, limit: int = wire.MAX_PAYLOAD_BYTES) -> bytes:
    msg = dict(EXAMPLES[msg_type])
    msg["pad"] = "x" * (limit + 1)
    return msgpack.packb(msg, use_bin_type=True)


def refused_by(service: str, msg_type: str, payload: bytes) -> bool:
    """What the receiving service must conclude: True = it has to refuse it."""
    try:
        msg = codec.decode(msg_type, payload)
    except InvalidMessage:
        return True
    if service in ("sim", "controller") and msg.get("names") != NAMES:
        return True
    if service == "recorder":
        try:
            codec.to_json(msg)
        except (TypeError, ValueError):
            return True
    return False


def rejected(bus: Bus, service: str, key: str) -> int:
    return bus.request(service, "status", {})["rejected"].get(key, 0)


# ----------------------------------------------------------------------------- streams


@pytest.mark.parametrize("key, msg_type, receivers", STREAMS, ids=[k for k, _, _ in STREAMS])
def test_every_stream_key_refuses_bad_payloads(rig, key, msg_type, receivers):
    local, bus, events, _ = rig
    before = {svc: rejected(bus, svc, key) for svc in receivers}
    pub = bus.publisher(key, express=False)
    sent = [oversized(msg_type)]
    pub.put_bytes(sent[0])

    @BARRAGE
    @given(payload=bad_payloads(msg_type))
    def barrage(payload):
        assume(all(refused_by(svc, msg_type, payload) for svc in receivers))
        pub.put_bytes(payload)
        sent.append(payload)

    barrage()
    pub.undeclare()
    assert len(sent) >= EXAMPLES_PER_KEY // 2
    for svc in receivers:
        want = before[svc] + len(sent)
        got = wait_for(lambda: rejected(bus, svc, key) >= want and rejected(bus, svc, key), 20.0, 0.05)
        assert got == want, f"{svc} counted {rejected(bus, svc, key) - before[svc]} of {len(sent)} bad payloads on {key}"
        TOTALS[(svc, key)] = TOTALS.get((svc, key), 0) + len(sent)
    def reporters():
        ev = [e for e in events.with_code("rejected_message") if e.get("data", {}).get("key") == key]
        return {e["source"] for e in ev} >= set(receivers)

    assert wait_for(reporters, 5.0), "each receiver reports rejections on events"
    assert local.dead() == {}


# ----------------------------------------------------------------------------- control queryables

def bad_requests():
    return st.one_of(
        st.binary(max_size=64),
        any_value.map(lambda v: msgpack.packb(v, use_bin_type=True)),
        # map-shaped, with an op that does not exist / of the wrong type, or extra keys
        st.fixed_dictionaries({"op": st.one_of(st.text(max_size=10).filter(lambda o: o not in wire.CONTROL_OPS),
                                               any_value)},
                              optional={"params": any_value, "x": any_value}).map(
            lambda m: msgpack.packb(m, use_bin_type=True)),
        # a real op with binary inside its params: refused before the handler runs
        st.fixed_dictionaries({"op": st.sampled_from(["reset", "configure", "start", "open", "close"]),
                               "params": st.dictionaries(st.text(max_size=6), st.binary(max_size=8),
                                                         min_size=1, max_size=3)}).map(
            lambda m: msgpack.packb(m, use_bin_type=True)),
    )


# Valid requests whose params the handler refuses (checked before anything changes).
REFUSED = {
    "sim": [{"op": "reset", "params": {"q0": [0.0] * 6}}, {"op": "reset", "params": {"q0": [9.0] * 7}},
            {"op": "reset", "params": {"config": {"payload_kg": -1}}}, {"op": "reset", "params": {"config": {"bogus": 1}}},
            {"op": "start", "params": {"duration": "long"}}, {"op": "estop", "params": {"release": "yes"}},
            {"op": "open", "params": {}}],
    "controller": [{"op": "configure", "params": {"controller": "lqr"}},
                   {"op": "configure", "params": {"gains": {"k2": -5}}},
                   {"op": "configure", "params": {"dt": "fast"}}, {"op": "configure", "params": {"pid_mode": 9}}],
    "recorder": [{"op": "open", "params": {"name": "../../etc/passwd.mcap"}}, {"op": "open", "params": {"name": 5}},
                 {"op": "close", "params": {}}, {"op": "reset", "params": {}}],
}


def _ask_raw(bus: Bus, service: str, payload: bytes | None) -> dict:
    replies = list(bus.session.get(bus.key(wire.CONTROL_KEYS[service]), payload=payload, timeout=10.0))
    oks = [r.ok for r in replies if r.ok is not None]
    assert len(oks) == 1, f"{service} gave {len(oks)} replies"
    return codec.decode(wire.CONTROL_REPLY, oks[0].payload.to_bytes())


@pytest.mark.parametrize("service", wire.SERVICES)
def test_control_queryables_refuse_bad_requests(rig, service):
    local, bus, events, _ = rig
    key = wire.CONTROL_KEYS[service]
    before = rejected(bus, service, key)
    sent = [None, b"", b"x" * (wire.MAX_CONTROL_PAYLOAD_BYTES + 1)] + [codec.encode(r) for r in REFUSED[service]]
    replies = [_ask_raw(bus, service, p) for p in sent]

    @BARRAGE
    @given(payload=bad_requests())
    def barrage(payload):
        try:
            req = codec.decode(wire.CONTROL_REQUEST, payload)
        except InvalidMessage:
            req = None
        assume(req is None or any(isinstance(v, bytes) for v in req.get("params", {}).values()))
        replies.append(_ask_raw(bus, service, payload))
        sent.append(payload)

    barrage()
    assert all(r["ok"] is False and r.get("error") for r in replies), [r for r in replies if r["ok"]]
    assert rejected(bus, service, key) == before + len(sent)
    TOTALS[(service, key)] = TOTALS.get((service, key), 0) + len(sent)
    assert wait_for(lambda: [e for e in events.with_code("rejected_message", service)
                             if e.get("data", {}).get("key") == key], 5.0)
    assert bus.request(service, "status", {})["service"] == service
    assert local.dead() == {}


# ----------------------------------------------------------------------------- sequence numbers

def test_sim_refuses_stale_future_and_foreign_commands(rig):
    """Every state is answered correctly, and every 10th also by a duplicate of the previous
    answer, one from the future and one for another trial: only the right ones are applied."""
    local, bus, events, _ = rig
    before = rejected(bus, "sim", wire.JOINT_COMMAND)
    extra = []
    pub = bus.publisher(wire.JOINT_COMMAND)

    def policy(st_):
        k = st_["seq"]
        if k % 10 == 5:
            threading.Thread(target=_send_extras, args=(k,), daemon=True).start()
        return wire.TORQUE_MODE, [0.0] * 7

    def _send_extras(k):
        for cmd in (joint_command(k - 1, trial_id="seqs"), joint_command(k + 500, trial_id="seqs"),
                    joint_command(k, trial_id="another-trial")):
            pub.put(cmd)
            extra.append(cmd)

    fake = FakeController(bus, policy)
    try:
        start_sim_trial(bus, "seqs", 0.2)
        summ = wait_sim_done(bus, 30.0)
    finally:
        fake.close()
    assert summ["commands_applied"] == 200 and summ["faults"] == []
    assert wait_for(lambda: rejected(bus, "sim", wire.JOINT_COMMAND) - before >= len(extra), 10.0)
    # counted per trial too (find_problems reads this), as stale (behind or foreign) and future
    assert sum(summ["rejected"].values()) >= len(extra) - 3  # the last burst may land after the trial
    assert summ["stale"] >= 2 * (len(extra) // 3 - 1) and summ["future"] >= len(extra) // 3 - 1


def test_controller_refuses_repeated_and_backward_states(rig):
    local, bus, events, _ = rig
    bus.request("controller", "configure", {"controller": "of2", "trial_id": "dup-states"})
    bus.request("controller", "start", {})
    before = rejected(bus, "controller", wire.JOINT_STATES)
    answers = []
    sub = bus.subscribe(wire.JOINT_COMMAND, lambda k, p: answers.append(codec.decode("JointCommand", p)["seq"]))
    pub = bus.publisher(wire.JOINT_STATES)
    try:
        for k in (0, 1, 2, 2, 1, 3):
            pub.put(joint_state(k, 0.001 * k, trial_id="dup-states"))
        assert wait_for(lambda: len([a for a in answers]) >= 4 and rejected(bus, "controller", wire.JOINT_STATES)
                        - before >= 2, 10.0)
    finally:
        stop = bus.request("controller", "stop", {})
        sub.undeclare()
        pub.undeclare()
    assert sorted(answers) == [0, 1, 2, 3]
    assert rejected(bus, "controller", wire.JOINT_STATES) - before == 2
    assert stop["rejected"] == {wire.JOINT_STATES: 2}  # this trial's, for find_problems


# ----------------------------------------------------------------------------- nothing lost silently

def test_recording_metadata_counts_messages_and_sequence_gaps(rig, tmp_path):
    local, bus, events, out = rig
    name = f"gaps-{unique_ns('r')}.mcap"
    opened = bus.request("recorder", "open", {"name": name, "trial_id": "gaps", "metadata": {"test": True}})
    states, refs = bus.publisher(wire.JOINT_STATES), bus.publisher(wire.REFERENCE)
    for k in (0, 1, 2, 5, 5, 6):  # 3 and 4 missing, 5 repeated
        states.put(joint_state(k, 0.001 * k, trial_id="gaps"))
    for k in range(5):
        refs.put({**EXAMPLES["Reference"], "seq": k, "t": 0.001 * k, "trial_id": "gaps"})
    expected = {wire.JOINT_STATES: 6, wire.REFERENCE: 5}
    closed = bus.request("recorder", "close", {"expected": expected, "wait_s": 10.0}, timeout=20.0)
    ch = closed["channels"]
    assert (ch[wire.JOINT_STATES]["count"], ch[wire.JOINT_STATES]["gaps"], ch[wire.JOINT_STATES]["duplicates"]) == (6, 2, 1)
    assert (ch[wire.REFERENCE]["count"], ch[wire.REFERENCE]["gaps"], ch[wire.REFERENCE]["duplicates"]) == (5, 0, 0)
    _, meta = read_recording(opened["path"], local.namespace)
    assert meta["of2.summary"]["channels"][wire.JOINT_STATES] == ch[wire.JOINT_STATES]
    assert meta["of2.summary"]["channels"][wire.REFERENCE]["count"] == 5
    problems = find_problems({}, closed, expected)
    assert any("2 message(s) missing" in p for p in problems)
    assert any("1 duplicate or out-of-order" in p for p in problems)
    states.undeclare()
    refs.undeclare()


def _cli_trial(local, out, inject=None):
    """`of2 trial tracking` against the running services; ``inject(bus, trial_id)`` runs
    once the trial's first states are on the bus."""
    done = threading.Event()
    if inject is not None:
        side = Bus(local.bus)
        seen = {}

        def on_state(key, payload):
            st_ = codec.decode("JointState", payload)
            if st_["seq"] >= 100 and not seen and st_["trial_id"].startswith("cli-"):
                seen["trial_id"] = st_["trial_id"]
                threading.Thread(target=lambda: (inject(side, st_), done.set()), daemon=True).start()

        sub = side.subscribe(wire.JOINT_STATES, on_state)
    res = CliRunner().invoke(app, ["trial", "tracking", "--duration", "0.6", "--connect", local.endpoint,
                                   "--namespace", local.namespace, "--out", str(out), "--json"])
    if inject is not None:
        assert done.wait(10), "nothing was injected"
        sub.undeclare()
        side.close()
    return res


def test_of2_trial_exits_zero_on_a_clean_trial(rig, monkeypatch):
    local, bus, events, out = rig
    monkeypatch.setattr(TrialSpec, "name", lambda self: "cli")
    res = _cli_trial(local, out)
    assert res.exit_code == 0, res.output
    assert '"problems": []' in res.output


def test_of2_trial_fails_loudly_on_a_rejected_command(rig, monkeypatch):
    local, bus, events, out = rig
    monkeypatch.setattr(TrialSpec, "name", lambda self: "cli")
    res = _cli_trial(local, out, inject=lambda side, st_: side.publisher(wire.JOINT_COMMAND).put_bytes(b"\xc1junk"))
    assert res.exit_code == 1, res.output
    assert "the trial's data is incomplete or suspect" in res.output
    assert f"sim rejected 1 message(s) on {wire.JOINT_COMMAND}" in res.output
    kept = res.output.split("recording kept at ")[-1].split()[0]
    assert kept.endswith(".mcap") and (out / kept.rsplit("/", 1)[-1]).exists()
    assert "Traceback" not in res.output


def test_of2_trial_fails_loudly_on_a_forged_duplicate_state(rig, monkeypatch):
    """A stranger republishes a state of the running trial: the controller refuses it and
    the recording counts a duplicate, so the trial is not reported clean."""
    local, bus, events, out = rig
    monkeypatch.setattr(TrialSpec, "name", lambda self: "cli")

    def forge(side, st_):
        side.publisher(wire.JOINT_STATES).put({**st_})

    res = _cli_trial(local, out, inject=forge)
    assert res.exit_code == 1, res.output
    assert "duplicate or out-of-order" in res.output
    assert f"controller rejected 1 message(s) on {wire.JOINT_STATES}" in res.output


# ----------------------------------------------------------------------------- afterwards

def test_after_the_barrage_every_service_is_alive_and_a_trial_runs_clean(rig):
    local, bus, events, out = rig
    assert local.dead() == {}
    for svc in wire.SERVICES:
        status = bus.request(svc, "status", {})
        for (who, key), n in TOTALS.items():
            if who == svc:
                assert status["rejected"].get(key, 0) >= n, (svc, key)
    result = run_trial(TrialSpec(duration=0.5), bus, out_dir=out)
    assert result.problems == []
    assert result.sim_summary["commands_applied"] == 500
