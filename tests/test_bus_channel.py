"""of2.bus.Channel: samples pulled with a blocking recv that still honours a timeout,
with its session-local wake-ups never mistaken for messages by anyone."""

from __future__ import annotations

import threading
import time

import pytest

from of2.bus import Bus, BusConfig
from of2.errors import ServiceUnavailable


@pytest.fixture()
def bus():
    with Bus(BusConfig(namespace=f"chan-test-{time.monotonic_ns()}")) as b:
        yield b


def test_recv_returns_samples_in_order_and_none_at_the_timeout(bus):
    ch = bus.channel("x/y")
    pub = bus.publisher("x/y")
    assert ch.try_recv() is None
    for timeout in (0.0001, 0.002, 0.03, 0.03):  # polled (under 0.2 ms) and waker-ended waits
        t0 = time.perf_counter()
        assert ch.recv(timeout) is None
        # Not before the timeout (a load on the machine can only lengthen the wait, so this
        # cannot fail for speed; how long past it is not this test's business).
        assert time.perf_counter() - t0 >= timeout * 0.95
    for i in range(5):
        pub.put_bytes(bytes([0x90 + i]))
    got = [ch.recv(2.0) for _ in range(5)]
    assert [p for _, p in got] == [bytes([0x90 + i]) for i in range(5)]
    assert all(k.endswith("/x/y") for k, _ in got)


def test_a_sample_ends_a_wait_without_deadline(bus):
    """recv(None) has no timeout to end it: only the sample can (a hang fails the run)."""
    ch = bus.channel("x/y")
    pub = bus.publisher("x/y")
    threading.Timer(0.05, lambda: pub.put_bytes(b"\x80")).start()
    assert ch.recv(None) == (bus.key("x/y"), b"\x80")
    assert ch.recv(0.05) is None  # and the waker of that wait does not end the next one early


def test_wake_ups_are_invisible_to_wildcard_channels_and_callbacks(bus):
    seen = []
    sub = bus.subscribe("**", lambda k, p: seen.append(p))
    wild = bus.channel("**")
    ch = bus.channel("x/y")
    for _ in range(3):
        assert ch.recv(0.02) is None  # each of these put a wake-up on this session
    assert wild.recv(0.02) is None
    time.sleep(0.1)
    assert seen == []
    sub.undeclare()


def test_recv_ends_when_the_session_closes():
    bus = Bus(BusConfig(namespace="chan-close"))
    ch = bus.channel("x/y")
    threading.Timer(0.1, bus.close).start()
    with pytest.raises(ServiceUnavailable):
        ch.recv(None)


def test_one_channels_wake_ups_do_not_end_anothers_wait(bus):
    """A '**' channel sees the wake-ups of a concrete channel of the same session."""
    wild = bus.channel("**")
    ch = bus.channel("x/y")
    other = threading.Thread(target=lambda: [ch.recv(0.01) for _ in range(20)])
    other.start()
    t0 = time.perf_counter()
    assert wild.recv(0.3) is None
    assert time.perf_counter() - t0 >= 0.28
    other.join()


def test_interrupt_ends_a_long_wait_and_a_stray_one_is_skipped(bus):
    """interrupt() ends the recv() in progress with None (long before its 30 s timeout: a
    broken interrupt hangs the test until the timeout, and the result then differs in kind:
    the recv returns None only after waiting 30 s, so the elapsed check fails); an
    interrupt with nobody waiting does not end the next recv, which still gets its sample."""
    ch = bus.channel("x/y")
    pub = bus.publisher("x/y")
    got = []
    waiter = threading.Thread(target=lambda: got.append((ch.recv(30.0), time.perf_counter())))
    waiter.start()
    time.sleep(0.2)  # the waiter is in recv() by now (if not, interrupt leaves a stray: it then waits 30 s)
    t0 = time.perf_counter()
    ch.interrupt()
    waiter.join(timeout=35.0)
    assert got and got[0][0] is None
    assert got[0][1] - t0 < 15.0  # ended by the interrupt, not by its 30 s timeout
    ch.interrupt()  # nobody waiting: a stray wake-up
    threading.Timer(0.1, lambda: pub.put_bytes(b"\x81")).start()
    assert ch.recv(5.0) == (bus.key("x/y"), b"\x81")
