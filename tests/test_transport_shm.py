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


def _ensemble_fields(seed: int) -> dict[str, np.ndarray]:
    """A B = 64 structure message's outputs: 1.3 MB on the wire."""
    rng = np.random.default_rng(seed)
    return {k: rng.standard_normal((64, 861)) for k in ("w", "dwdx", "dwdt")}


def test_write_to_writes_the_bytes_of_write_whatever_the_buffer_held():
    """Every byte is written (the buffer starts as garbage), the step, the time
    and a group included; non-contiguous arrays go in C order."""
    fields = _ensemble_fields(2)
    fields["dwdx"] = np.asfortranarray(fields["dwdx"])
    writer = wire.StepWriter(RUN, "structure", {k: v.shape for k, v in fields.items()}, group=3)
    buf = bytearray(b"\xa5" * writer.size)
    assert writer.write_to(buf, 2**40 + 3, 0.123456789, fields)
    assert buf == writer.write(2**40 + 3, 0.123456789, fields)
    env = wire.decode(bytes(buf), run_id=RUN)
    assert (env.step, env.t, env.group) == (2**40 + 3, 0.123456789, 3)
    for k, v in fields.items():
        assert np.array_equal(env.fields[k], v)


class _BytesOnly:
    """A buffer that, like zenoh 1.10's ``ZShmMut``, takes only bytes and bytearray."""

    def __init__(self, n: int) -> None:
        self.data = bytearray(b"\xa5" * n)

    def __setitem__(self, key: slice, value) -> None:
        if not isinstance(value, (bytes, bytearray)):
            raise TypeError("expected bytes like argument")
        if len(value) != len(range(*key.indices(len(self.data)))):
            raise ValueError("lvalue and rvalue have different structures")
        self.data[key] = value


def test_write_to_a_buffer_taking_only_bytes_stages_each_array():
    """Arrays of two sizes, one of them non-contiguous, written step after step
    through the writer's staging buffers: the bytes of ``write`` each time."""
    shapes = {"a": (64, 861), "b": (64, 861), "q": (15,), "empty": (0, 861)}
    writer = wire.StepWriter(RUN, "structure", shapes)
    reference = wire.StepWriter(RUN, "structure", shapes)
    rng = np.random.default_rng(5)
    for k in range(3):
        fields = {n: rng.standard_normal(s) for n, s in shapes.items()}
        fields["b"] = np.asfortranarray(fields["b"])
        buf = _BytesOnly(writer.size)
        assert writer.write_to(buf, k, k * 1e-5, fields)
        assert buf.data == reference.write(k, k * 1e-5, fields)


@pytest.mark.parametrize(
    "bad",
    [
        {"w": np.zeros((64, 861))},  # a field missing
        {"w": np.zeros((64, 860)), "dwdx": np.zeros((64, 861)), "dwdt": np.zeros((64, 861))},
        {
            "w": np.zeros((64, 861), np.float32),
            "dwdx": np.zeros((64, 861)),
            "dwdt": np.zeros((64, 861)),
        },
        {"w": np.zeros((64, 861)), "dwdx": np.zeros((64, 861)), "p": np.zeros((64, 861))},
    ],
    ids=["missing", "shape", "dtype", "name"],
)
def test_write_to_refuses_other_fields_and_writes_nothing(bad):
    writer = wire.StepWriter(RUN, "structure", {k: (64, 861) for k in ("w", "dwdx", "dwdt")})
    buf = bytearray(b"\xa5" * writer.size)
    assert not writer.write_to(buf, 1, 1e-5, bad)
    assert buf == b"\xa5" * writer.size


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    "mode", ["shm", "receiver without shm", "publisher without shm"], ids=lambda m: m
)
def test_put_step_delivers_the_bytes_of_write(mode):
    """Between two sessions on loopback, ``put_step`` delivers exactly the bytes
    ``StepWriter.write`` returns, step after step, as a shared-memory buffer to a
    peer that negotiated shared memory, as bytes to one that did not and from a
    publisher without shared memory; a wrong-shape outputs dict is refused."""
    ep = loopback_endpoint(free_tcp_port())
    rx_settings = peer_settings([ep], [])
    if mode == "receiver without shm":
        rx_settings = replace(rx_settings, extra={"transport/shared_memory/enabled": False})
    rx = open_session(rx_settings)
    tx = open_session(peer_settings([], [ep]))
    key = "panelcosim/shmtest/fields/structure"
    try:
        sub = rx.declare_subscriber(key)
        pub = host.StepPublisher(tx, key, shm=mode != "publisher without shm")
        shapes = {k: (64, 861) for k in ("w", "dwdx", "dwdt")}
        writer = wire.StepWriter(RUN, "structure", shapes)
        reference = wire.StepWriter(RUN, "structure", shapes)  # the old path's bytes
        assert writer.size >= host.SHM_MIN_BYTES
        probe = _ensemble_fields(0)
        sample = None
        deadline = time.monotonic() + 10
        while sample is None and time.monotonic() < deadline:  # until the routes are up
            assert pub.put_step(writer, 0, 0.0, probe)
            sample = _next(sub, 0.2)
        assert sample is not None, "no message arrived"
        while _next(sub, 0.2) is not None:  # late probes
            pass
        for k in range(1, 6):
            fields = _ensemble_fields(k)
            assert pub.put_step(writer, k, k * 1e-5, fields)
            sample = _next(sub, 5.0)
            assert sample is not None, f"step {k} did not arrive"
            got = sample.payload.to_bytes()
            assert got == bytes(reference.write(k, k * 1e-5, fields))
            if mode != "publisher without shm":  # (zenoh's own shm transport may kick in)
                assert (sample.payload.as_shm() is not None) == (mode == "shm")
            env = wire.decode(got, run_id=RUN)
            assert (env.kind, env.sender, env.step, env.t) == ("fields", "structure", k, k * 1e-5)
            for name, v in fields.items():
                assert np.array_equal(env.fields[name], v)
        wrong = {**_ensemble_fields(9), "w": np.zeros((64, 860))}
        assert not pub.put_step(writer, 6, 6e-5, wrong)
        assert _next(sub, 0.3) is None, "a refused message was published"
        pub.undeclare()
        sub.undeclare()
    finally:
        tx.close()
        rx.close()


def test_put_step_falls_back_to_write_when_no_buffer_can_be_allocated(monkeypatch, caplog):
    """A full pool: the message goes out as ``write`` made it, with one warning;
    small messages never ask for a buffer."""
    from zenoh import shm

    class Provider:
        allocs = 0

        @staticmethod
        def default_backend(size):
            return Provider()

        def alloc(self, n, policy=None):
            Provider.allocs += 1
            raise RuntimeError("pool full")

    monkeypatch.setattr(shm, "ShmProvider", Provider)
    session = _Session()
    pub = host.StepPublisher(session, "panelcosim/shmtest/fields/structure")
    fields = _ensemble_fields(4)
    writer = wire.StepWriter(RUN, "structure", {k: v.shape for k, v in fields.items()})
    small = {"x": np.arange(4.0)}
    small_writer = wire.StepWriter(RUN, "structure", {"x": (4,)})
    expected = wire.StepWriter(RUN, "structure", {k: v.shape for k, v in fields.items()})
    sent = session.publisher.sent  # the writer's own buffer: check each at once
    with caplog.at_level("WARNING", logger=host.__name__):
        for k in (5, 6):
            assert pub.put_step(writer, k, k * 1e-5, fields)
            assert bytes(sent[-1]) == bytes(expected.write(k, k * 1e-5, fields))
        assert pub.put_step(small_writer, 6, 6e-5, small)
        assert bytes(sent[-1]) == bytes(small_writer.write(6, 6e-5, small))
        assert not pub.put_step(writer, 7, 7e-5, small)
    assert len(sent) == 3 and Provider.allocs == 3  # the refused message tried one too
    warnings = [r for r in caplog.records if "shared memory" in r.getMessage()]
    assert len(warnings) == 1 and "pool full" in warnings[0].getMessage()
