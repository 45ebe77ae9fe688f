"""The components' step subscriber polls for a message, then blocks: it gets
every message however late, spends CPU only within its polling time, and sees
the local wake-up messages the host uses for faults."""

from __future__ import annotations

import threading
import time

import pytest
import zenoh

from orchestrator.transport.host import StepSubscriber
from orchestrator.transport.session import open_session, peer_settings
from tests.transport_procs import endpoint

KEY = "panelcosim/poll-test/fields/fluid"


@pytest.fixture(scope="module")
def sessions():
    ep = endpoint()
    rx = open_session(peer_settings([ep], []))
    tx = open_session(peer_settings([], [ep]))
    yield rx, tx
    tx.close()
    rx.close()


def _put_later(session: zenoh.Session, delay: float, payload: bytes, **kw) -> threading.Thread:
    t = threading.Thread(target=lambda: (time.sleep(delay), session.put(KEY, payload, **kw)))
    t.start()
    return t


def _ready(rx, tx) -> StepSubscriber:
    """A subscriber that the other session already knows (the first put arrives)."""
    sub = StepSubscriber(rx, KEY, poll_s=0.0)
    deadline = time.monotonic() + 10
    while sub.try_recv() is None:
        assert time.monotonic() < deadline, "the subscriber never got a message"
        tx.put(KEY, b"hello")
        time.sleep(0.02)
    time.sleep(0.1)
    while sub.try_recv() is not None:
        pass
    return sub


@pytest.mark.timeout(60)
def test_polling_and_blocking_both_deliver_and_only_polling_spends_cpu(sessions) -> None:
    rx, tx = sessions
    sub = _ready(rx, tx)
    try:
        cases = [  # poll_s, delay of the message, s
            (0.4, 0.15),  # arrives while polling
            (0.05, 0.3),  # arrives after the polling time: the wait blocked
            (0.0, 0.2),  # blocking at once
        ]
        for poll_s, delay in cases:
            sub.poll_s = poll_s
            payload = f"step {poll_s} {delay}".encode()
            t = _put_later(tx, delay, payload)
            w0, c0 = time.perf_counter(), time.thread_time()
            got = sub.recv().payload.to_bytes()
            wall, cpu = time.perf_counter() - w0, time.thread_time() - c0
            t.join()
            assert got == payload
            assert wall >= delay * 0.9
            polled = min(poll_s, delay)
            # polling keeps this thread on a core (sched_yield returns at once when
            # nothing else waits); blocking costs next to nothing
            if polled >= 0.1:
                assert cpu > 0.25 * polled, (poll_s, delay, wall, cpu)
            assert cpu < polled + 0.05, (poll_s, delay, wall, cpu)
    finally:
        sub.undeclare()


@pytest.mark.timeout(30)
def test_a_local_wake_up_reaches_a_polling_subscriber(sessions) -> None:
    rx, _ = sessions
    # the host delivers a lost peer as a message put on its own input key, locally
    sub = StepSubscriber(rx, KEY, poll_s=0.5)
    try:
        t = _put_later(rx, 0.1, b"fault", allowed_destination=zenoh.Locality.SESSION_LOCAL)
        assert sub.recv().payload.to_bytes() == b"fault"
        t.join()
        t = _put_later(rx, 0.7, b"late", allowed_destination=zenoh.Locality.SESSION_LOCAL)
        assert sub.recv().payload.to_bytes() == b"late"  # after the polling time
        t.join()
    finally:
        sub.undeclare()


@pytest.mark.parametrize("poll_s", [-1e-3, float("inf"), float("nan")])
def test_bad_polling_time_is_refused(sessions, poll_s) -> None:
    rx, _ = sessions
    with pytest.raises(ValueError, match="poll_s"):
        StepSubscriber(rx, KEY, poll_s=poll_s)
