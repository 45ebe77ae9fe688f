"""Shared memory is an optimisation of the step messages, never a requirement.

A component puts large step messages through a zenoh shared-memory buffer
(:class:`orchestrator.transport.host.StepPublisher`); a peer that did not
negotiate shared memory (another language, another host, shared memory
disabled) must receive the same bytes, and one that did gets the buffer itself.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from orchestrator.transport import host, wire
from orchestrator.transport.session import (
    free_tcp_port,
    loopback_endpoint,
    open_session,
    peer_settings,
)

RUN = "shmtest"


@pytest.mark.parametrize("receiver_shm", [False, True])
def test_large_step_message_reaches_a_peer_with_and_without_shared_memory(receiver_shm):
    ep = loopback_endpoint(free_tcp_port())
    rx_settings = peer_settings([ep], [])
    if not receiver_shm:
        rx_settings = replace(rx_settings, extra={"transport/shared_memory/enabled": False})
    rx = open_session(rx_settings)
    tx = open_session(peer_settings([], [ep]))
    try:
        sub = rx.declare_subscriber("panelcosim/shmtest/fields/structure")
        pub = host.StepPublisher(tx, "panelcosim/shmtest/fields/structure")
        rng = np.random.default_rng(1)
        fields = {k: rng.standard_normal((16, 861)) for k in ("w", "dwdx", "dwdt")}
        writer = wire.StepWriter(RUN, "structure", {k: v.shape for k, v in fields.items()})
        msg = writer.write(7, 7e-5, fields)
        assert len(msg) >= host.SHM_MIN_BYTES
        expected = bytes(msg)
        sample = None
        deadline = time.monotonic() + 10
        while sample is None and time.monotonic() < deadline:  # until the routes are up
            pub.put(msg)
            sample = _next(sub, 0.2)
        assert sample is not None, "no message arrived"
        assert sample.payload.to_bytes() == expected
        assert (sample.payload.as_shm() is not None) == receiver_shm
        got = wire.StepReader(RUN, "structure", {k: v.shape for k, v in fields.items()}).read(
            sample.payload.to_bytes(), 7
        )
        for k, v in fields.items():
            assert np.array_equal(got[k], v)
        pub.undeclare()
        sub.undeclare()
    finally:
        tx.close()
        rx.close()


def _next(sub, timeout: float):
    """The next sample within ``timeout`` s, or None."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = sub.try_recv()
        if s is not None:
            return s
        time.sleep(0.005)
    return None


class _Publisher:
    """A zenoh publisher that keeps what it is given."""

    def __init__(self) -> None:
        self.sent: list = []

    def put(self, msg) -> None:
        self.sent.append(msg)


class _Session:
    def __init__(self) -> None:
        self.publisher = _Publisher()

    def declare_publisher(self, key, **kwargs):
        return self.publisher


def test_a_pool_that_cannot_grow_puts_bytes_from_then_on_and_says_so(monkeypatch, caplog):
    """The first pool serves a message; growing it for a larger one fails: that
    message and later ones go out as bytes, with one warning, no retries and the
    old pool's size kept."""
    from zenoh import shm

    made: list[int] = []

    class Provider:
        @staticmethod
        def default_backend(size):
            made.append(size)
            if len(made) > 1:
                raise RuntimeError("no room")
            return Provider()

        def alloc(self, n, policy=None):
            return bytearray(n)

    monkeypatch.setattr(shm, "ShmProvider", Provider)
    session = _Session()
    pub = host.StepPublisher(session, "panelcosim/shmtest/fields/structure")
    small, large = b"s" * host.SHM_MIN_BYTES, b"L" * (5 << 20)
    with caplog.at_level("WARNING", logger=host.__name__):
        pub.put(small)
        pub.put(large)
        pub.put(large)
        pub.put(small)
    sent = session.publisher.sent
    assert [type(m) for m in sent] == [bytearray, bytes, bytes, bytes]
    assert [bytes(m) for m in sent] == [small, large, large, small]
    assert made == [16 << 20, 8 * len(large)] and pub._pool == 16 << 20
    warnings = [r for r in caplog.records if "shared memory" in r.getMessage()]
    assert len(warnings) == 1 and "no room" in warnings[0].getMessage()
