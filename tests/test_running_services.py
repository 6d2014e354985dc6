"""A trial beside running services: which ones it uses is decided by a condition and said in
one line, and ``--out`` is where its recording ends up, wherever the recorder writes.

Real services as OS processes over loopback Zenoh (a router process where a router is the
condition), real trials, the recordings read back.
"""

from __future__ import annotations

import time

import pytest

from of2 import recording, wire
from of2.bus import Bus, BusConfig
from of2.errors import ServiceUnavailable
from of2tools.deploy.local import LocalServices
from of2tools.run.trial import RUNNING_WAIT_S, Session, TrialSpec

from .kit import ClientServices, RouterProcess, free_tcp_port, service_stack, unique_ns


def test_out_is_where_the_recording_ends_up_beside_running_services(tmp_path):
    """`of2 up --out A` then `of2 trial --out B`: the recorder writes into A, the file ends in B."""
    own, asked = tmp_path / "recorder-folder", tmp_path / "asked"
    said: list[str] = []
    with service_stack(own, "deliver") as (local, _bus, _events, _out):
        with Session(local.bus, asked, spawn="auto", announce=said.append) as session:
            res = session.run(TrialSpec(duration=0.2))
    assert res.path.parent == asked and res.path.is_file(), res.path
    assert not list(own.glob("*.mcap")), "the recording stayed in the recorder's own folder"
    assert len(recording.read_trial(res.path).t) == 200
    assert len(said) == 1 and "running services at" in said[0], said


def test_a_file_of_that_name_in_out_is_not_replaced(tmp_path):
    own, asked = tmp_path / "recorder-folder", tmp_path / "asked"
    with service_stack(own, "deliver2") as (local, _bus, _events, _out):
        with Session(local.bus, asked) as session:
            first = session.run(TrialSpec(duration=0.1, label="same"))
            stray = own / "x.mcap"
            stray.write_bytes(first.path.read_bytes())
            (asked / "x.mcap").write_bytes(b"mine")
            with pytest.raises(Exception, match="exists already"):
                session.deliver(stray)
    assert (asked / "x.mcap").read_bytes() == b"mine" and stray.is_file()


def test_a_router_without_all_services_is_named_not_bypassed(tmp_path):
    """A router answers (as `of2 up`'s would) but one service is missing: the trial names it
    after a bounded wait instead of silently starting a second stack of its own."""
    ns = unique_ns("routerwait")
    with RouterProcess(log_path=tmp_path / "router.log") as router:
        with ClientServices(router.endpoint, ns, tmp_path / "two", names=("sim", "recorder")) as two:
            with Bus(BusConfig(mode="client", connect=(router.endpoint,), namespace=ns)) as bus:
                assert not bus.wait_alive(("sim", "recorder"), timeout=60.0), two.log("sim")[-2000:]
            said: list[str] = []
            started_own: list[str] = []
            session = Session(BusConfig(namespace=ns), tmp_path / "out", spawn="auto", announce=said.append,
                              router=router.endpoint,
                              local_factory=lambda n, o: started_own.append(n) or pytest.fail("started its own"))
            t0 = time.monotonic()
            with pytest.raises(ServiceUnavailable) as err:
                session.__enter__()
            took = time.monotonic() - t0
    assert started_own == []
    text = str(err.value)
    assert "not running" in text and "controller" in text and router.endpoint in text, text
    assert "sim" not in text.split("not running")[1].split(";")[0], text  # only the missing one is named
    assert took >= RUNNING_WAIT_S - 0.5  # it waited (a lower bound: load only lengthens a wait)
    assert len(said) == 1 and f"router {router.endpoint}" in said[0], said


def test_without_a_router_the_trial_says_it_starts_its_own(tmp_path):
    """The line comes before the services' slow start (their imports take seconds)."""
    said: list[str] = []
    said_when_starting: list[int] = []

    def start_own(ns, out):
        said_when_starting.append(len(said))
        return LocalServices(ns, out)

    nobody = f"tcp/127.0.0.1:{free_tcp_port()}"
    with Session(BusConfig(namespace=unique_ns("ownstack")), tmp_path, announce=said.append,
                 router=nobody, local_factory=start_own) as session:
        assert session.local is not None
        res = session.run(TrialSpec(duration=0.1))
    assert res.path.parent == tmp_path
    assert len(said) == 1 and "own sim, controller and recorder on loopback" in said[0], said
    assert said_when_starting == [1]
