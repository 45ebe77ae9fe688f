"""The component side of a distributed run: one component served in a process.

A :class:`ComponentHost` wraps any object implementing the contract of
:mod:`components.contract` (or an :class:`~orchestrator.transport.ensemble.Ensemble`
of them) and joins a run:

1. it declares its data subscriber (the upstream component's outputs), its
   control queryable and a liveliness subscriber, then its own liveliness token;
2. between schedules its main thread answers control calls (``describe``,
   ``initialize``, ``step``, ``get_state``, ``set_state``, ``ensemble``,
   ``run``, ``terminate``);
3. a ``run`` call hands it a schedule: a range of steps of the loosely coupled
   scheme. The fields then flow component to component, one round trip per
   step, without passing through the orchestrator.

The hot path polls, then blocks on, the data subscriber's FIFO (the fastest
receive the zenoh Python API offers), or in a schedule with ``mailbox`` the
upstream's same-host mailbox (:mod:`orchestrator.transport.mailbox`) and the
same FIFO for doorbells. It has no timeout, so every event that must end the
wait (a peer's liveliness token vanishing, an ``abort`` or ``terminate`` call)
is delivered as a session-local ``fault`` message on the same key. A message
that fails the protocol checks is rejected, reported on ``report/<name>`` and
the wait goes on; the orchestrator decides to stop the run.
"""

from __future__ import annotations

import functools
import gc
import logging
import os
import queue
import re
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import zenoh
from threadpoolctl import threadpool_limits

from components.contract import Component, Fields
from components.errors import ComponentDiedError, PanelCosimError, ProtocolError
from orchestrator.transport import codec, keys, mailbox, wire

log = logging.getLogger(__name__)

LEADER = "leader"
"""Role of the component that owns the state at ``t_k`` (the structure): it
publishes its outputs at step ``k0``, then for each ``k`` reads the upstream
outputs of step ``k`` and publishes its own at ``k + 1``."""
FOLLOWER = "follower"
"""Role of a quasi-steady component (the fluid): for each ``k`` it reads the
upstream outputs of step ``k`` and publishes its own at step ``k``."""


@dataclass(frozen=True)
class Schedule:
    """A range of steps of the loose scheme, as handed out by the orchestrator.

    Parameters
    ----------
    k0 : int
        First step index; ``t_k = k * dt``.
    n_steps : int
        Number of steps.
    dt : float
        Time step, in s.
    role : str
        :data:`LEADER` or :data:`FOLLOWER`.
    reads : dict of str to tuple of int
        Upstream fields passed to ``step`` and their exact shapes.
    record : tuple of str
        Output fields the leader also sends to the orchestrator, batched on
        ``record/<name>`` (the orchestrator does not wake up every step).
    record_max : int
        Largest batch, in steps.
    record_interval_s : float
        Longest wall time a step waits in a batch, in s.
    send : tuple of str
        Outputs published each step (what the other side reads); empty: all.
    groups : tuple of int
        Pipelined ensemble: the sizes of the consecutive groups of members the
        B cases are split into (summing to B; ``reads`` keep the whole
        ensemble's shapes). Each step then goes group by group, each group's
        fields in a message of its own (version 2, with ``group``), so one
        component steps a group while the other computes the previous one.
        Empty: the whole ensemble (or the single component) in one message.
    mailbox : str
        Non-empty: step messages go through same-host shared-memory mailboxes
        (:mod:`orchestrator.transport.mailbox`), with zenoh doorbells, instead
        of zenoh samples, their files named with this token (hex digits, the
        orchestrator's for the run); the orchestrator sets it only for
        processes it spawned on its own host. Empty: zenoh samples.
    """

    k0: int
    n_steps: int
    dt: float
    role: str
    reads: dict[str, tuple[int, ...]]
    record: tuple[str, ...] = ()
    record_max: int = 512
    record_interval_s: float = 0.02
    send: tuple[str, ...] = ()
    groups: tuple[int, ...] = ()
    mailbox: str = ""

    @classmethod
    def from_wire(cls, m: Mapping[str, Any]) -> Schedule:
        try:
            s = cls(
                k0=int(m["k0"]),
                n_steps=int(m["n_steps"]),
                dt=float(m["dt"]),
                role=str(m["role"]),
                reads={str(k): tuple(int(x) for x in v) for k, v in m["reads"].items()},
                record=tuple(str(x) for x in m.get("record", ())),
                record_max=int(m.get("record_max", 512)),
                record_interval_s=float(m.get("record_interval_s", 0.02)),
                send=tuple(str(x) for x in m.get("send", ())),
                groups=tuple(int(x) for x in m.get("groups", ())),
                mailbox=str(m.get("mailbox", "")),
            )
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise ProtocolError(f"malformed schedule {m!r}: {exc}") from None
        if s.role not in (LEADER, FOLLOWER) or s.n_steps < 0 or s.k0 < 0 or not s.dt > 0:
            raise ProtocolError(f"invalid schedule {m!r}")
        if not re.fullmatch(r"[0-9a-f]{0,32}", s.mailbox):
            raise ProtocolError(f"schedule mailbox {s.mailbox!r}: not a token of hex digits")
        if any(g <= 0 for g in s.groups):
            raise ProtocolError(f"schedule groups {list(s.groups)}: sizes must be positive")
        return s

    def to_wire(self) -> dict[str, Any]:
        return {
            "k0": self.k0,
            "n_steps": self.n_steps,
            "dt": self.dt,
            "role": self.role,
            "reads": {k: list(v) for k, v in self.reads.items()},
            "record": list(self.record),
            "record_max": self.record_max,
            "record_interval_s": self.record_interval_s,
            "send": list(self.send),
            "groups": list(self.groups),
            "mailbox": self.mailbox,
        }


SHM_MIN_BYTES = 1 << 16
"""Step messages at least this large (ensembles: B x 3 x 861 doubles) are
copied once into a zenoh shared-memory buffer and put from there. Zenoh
hands a shared-memory buffer to a peer on the same host that negotiated shared
memory, and sends its bytes like any payload to one that did not (another
language, another host, ``transport/shared_memory/enabled = false``), so the
wire protocol does not change. Smaller messages go through zenoh's own
shared-memory transport optimization (on by default for messages of 3 kB and
more); for large ones the explicit buffer saves a copy and an allocation of
the message per put (the bare ping-pong of an ensemble of 64, 1.3 MB out and
0.44 MB back: about 670 -> 510 us per round trip)."""


class StepPublisher:
    """The publisher of a component's step messages (express, blocking).

    :meth:`put` sends a message of at least :data:`SHM_MIN_BYTES` through a
    shared-memory buffer when one can be allocated (never blocking for it),
    anything else as is. :meth:`put_step` does the same with a message a
    :class:`~orchestrator.transport.wire.StepWriter` writes, straight into the
    shared-memory buffer.

    Parameters
    ----------
    session : zenoh.Session
    key : str
        Key expression to publish on.
    shm : bool
        Use shared-memory buffers for large messages.
    """

    def __init__(self, session: zenoh.Session, key: str, *, shm: bool = True) -> None:
        self.publisher = session.declare_publisher(
            key, congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        self._shm = shm
        self._provider: Any = None
        self._pool = 0
        self._policy: Any = None
        self._alloc_failed = False

    def put(self, msg: bytes | bytearray) -> None:
        """Publish ``msg`` (copied before this returns: the caller may reuse it)."""
        n = len(msg)
        if self._shm and n >= SHM_MIN_BYTES:
            buf = self._alloc(n)
            if buf is not None:
                buf[:] = msg
                self.publisher.put(buf)
                return
        self.publisher.put(msg)

    def put_step(
        self, writer: wire.StepWriter, step: int, t: float, fields: Mapping[str, np.ndarray]
    ) -> bool:
        """Publish ``writer``'s message of ``step`` at time ``t`` (s).

        The same bytes as ``put(writer.write(step, t, fields))``. A message of
        at least :data:`SHM_MIN_BYTES` is written straight into a fresh
        shared-memory buffer (:meth:`~orchestrator.transport.wire.StepWriter.write_to`),
        not through the writer's own message buffer; when none can be
        allocated, and for smaller messages, it goes through ``writer.write``.

        Returns
        -------
        bool
            False, with nothing published, when ``fields`` does not have the
            names, shapes and dtype of ``writer`` (encode the message otherwise).
        """
        if self._shm and writer.size >= SHM_MIN_BYTES:
            buf = self._alloc(writer.size)
            if buf is not None:
                if not writer.write_to(buf, step, t, fields):
                    return False  # the buffer goes back to the pool
                self.publisher.put(buf)
                return True
        msg = writer.write(step, t, fields)
        if msg is None:
            return False
        self.publisher.put(msg)
        return True

    def _alloc(self, n: int) -> Any:
        """A shared-memory buffer of ``n`` bytes, or None to put ``n`` bytes as is.

        The pool grows (a new provider) for a message over a quarter of it; if
        no provider can be made, shared memory is given up for good (logged
        once); a full pool puts that message as bytes (logged once).
        """
        try:
            if self._provider is None or 4 * n > self._pool:
                from zenoh import shm

                # a few messages in flight: the receivers drop theirs at once
                pool = max(16 << 20, 8 * n)
                try:
                    provider = shm.ShmProvider.default_backend(pool)
                except Exception as exc:  # none here (info) or none that large (warning)
                    self._shm = False
                    log.log(
                        logging.INFO if self._provider is None else logging.WARNING,
                        "no zenoh shared memory pool of %d bytes (%s); step messages "
                        "are put as bytes from now on",
                        pool,
                        exc,
                    )
                    return None
                self._provider, self._pool = provider, pool
                self._policy = shm.GarbageCollect()
            return self._provider.alloc(n, policy=self._policy)
        except Exception as exc:  # the pool is full: this message as bytes
            if not self._alloc_failed:
                self._alloc_failed = True
                log.warning(
                    "zenoh shared memory allocation of %d bytes failed (%s); such "
                    "messages are put as bytes (logged once)",
                    n,
                    exc,
                )
            return None

    def undeclare(self) -> None:
        self.publisher.undeclare()


POLL_S = 1e-3
"""How long, in s, a component polls for its next step message before it
blocks (the case's ``[transport] poll_us``; 0: block at once)."""

_yield: Callable[[], None] = getattr(os, "sched_yield", lambda: time.sleep(0))


class StepSubscriber:
    """The subscriber of a component's input step messages: polls, then blocks.

    :meth:`recv` tries the subscriber's queue, yielding the CPU between tries
    (``sched_yield``, which also releases the GIL for zenoh's callbacks), for
    up to ``poll_s``; then it blocks. A blocked thread is woken through the
    kernel when zenoh's receive task queues the message, and on a virtual
    machine through a halted vCPU as well: tens of microseconds per message,
    twice per round trip. A polling thread sees the message as soon as it is
    queued (MPI libraries poll the same way). The cost is a core kept busy
    while the component waits, at most ``poll_s`` per wait.

    Parameters
    ----------
    session : zenoh.Session
    key : str
        Key expression to subscribe to.
    poll_s : float
        Polling time before blocking, in s (0: block at once).
    """

    def __init__(self, session: zenoh.Session, key: str, *, poll_s: float = POLL_S) -> None:
        if not (poll_s >= 0.0 and poll_s < float("inf")):
            raise ValueError(f"poll_s must be finite and >= 0, got {poll_s}")
        self.subscriber = session.declare_subscriber(key)
        self.poll_s = float(poll_s)
        self.try_recv = self.subscriber.try_recv

    def recv(self) -> zenoh.Sample:
        """The next message (waits for it as long as it takes)."""
        try_recv = self.try_recv
        m = try_recv()
        if m is not None:
            return m
        if self.poll_s > 0.0:
            now = time.perf_counter
            deadline = now() + self.poll_s
            while now() < deadline:
                _yield()
                m = try_recv()
                if m is not None:
                    return m
        return self.subscriber.recv()

    def undeclare(self) -> None:
        self.subscriber.undeclare()


class _Abort(Exception):
    """The current schedule must end (peer gone, abort or terminate call)."""


class ComponentHost:
    """Serve one component (or ensemble) of run ``run_id`` on ``session``.

    Parameters
    ----------
    session : zenoh.Session
        An open session (see :mod:`orchestrator.transport.session`).
    run_id : str
        Run to join.
    name : str
        This component's name (``"structure"``, ``"fluid"``).
    upstream : str
        Name of the component whose outputs this one reads.
    factory : callable
        ``factory() -> Component``; called once now and again per ensemble member.
    wait_s : float or None
        How long to wait for an orchestrator before giving up (None: forever).
    poll_s : float
        How long to poll for each step message before blocking, in s
        (:class:`StepSubscriber`).
    """

    def __init__(
        self,
        session: zenoh.Session,
        run_id: str,
        name: str,
        upstream: str,
        factory: Callable[[], Component],
        *,
        wait_s: float | None = None,
        poll_s: float = POLL_S,
    ) -> None:
        self.session = session
        self.run_id = keys.check_name("transport.run_id", run_id)
        self.name = keys.check_name("component name", name)
        self.upstream = keys.check_name("component name", upstream)
        self.factory = factory
        self.component: Any = factory()
        self.wait_s = wait_s
        self._control: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self._alive: set[str] = set()
        self._alive_cv = threading.Condition()
        self._wakes: list[str] = []  # the reasons of every _wake, in order
        self._orchestrator_seen = False
        # (step, groups) of the last outputs published as a whole step
        self._published: tuple[int, tuple[int, ...]] | None = None
        self._last_outputs: Fields | None = None
        # the layout of the last step message, per group (None: no groups)
        self._writers: dict[int | None, wire.StepWriter] = {}
        self._step_now = 0  # the step the schedule is at, for its log lines
        # same-host mailboxes (a schedule with ``mailbox``), per group (None: no groups)
        self._use_mailbox = ""  # the schedule's mailbox token ("": zenoh samples)
        self._grouped = False
        self._outboxes: dict[int | None, mailbox.MailboxWriter] = {}
        self._inboxes: dict[int | None, mailbox.MailboxReader] = {}
        self._poll_s = float(poll_s)
        self._in_key = keys.fields(run_id, upstream)
        self._data = StepSubscriber(session, self._in_key, poll_s=poll_s)
        self._pub = StepPublisher(session, keys.fields(run_id, name))
        self._records = session.declare_publisher(
            keys.record(run_id, name), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._reports = session.declare_publisher(
            keys.report(run_id, name), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._queryable = session.declare_queryable(keys.rpc(run_id, name), self._on_query)
        self._live_sub = session.liveliness().declare_subscriber(
            keys.alive_all(run_id), self._on_liveliness, history=True
        )
        self._token = session.liveliness().declare_token(keys.alive(run_id, name))

    # -- callbacks (zenoh threads) -------------------------------------------------

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            env = wire.decode(
                query.payload.to_bytes() if query.payload else b"",
                run_id=self.run_id,
                kinds=("request",),
            )
        except ProtocolError as exc:
            log.warning("%s: rejected control request: %s", self.name, exc)
            self._report(exc, step=-1)
            query.reply_err(
                wire.encode(
                    self.run_id,
                    "reply",
                    self.name,
                    -1,
                    0.0,
                    body={"error": codec.error_to_wire(exc)},
                )
            )
            return
        op = env.body.get("op") if isinstance(env.body, dict) else None
        if op in ("abort", "terminate"):  # answered in the serve loop: end a schedule first
            self._wake(f"{op} requested by the orchestrator")
        self._control.put((query, env))

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        who = keys.last_chunk(sample.key_expr)
        with self._alive_cv:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(who)
                if who == keys.ORCHESTRATOR:
                    self._orchestrator_seen = True
            else:
                self._alive.discard(who)
            self._alive_cv.notify_all()
        if sample.kind == zenoh.SampleKind.DELETE:
            if who in (self.upstream, keys.ORCHESTRATOR):
                self._wake(f"{who!r} is gone (liveliness token dropped)")
            self._control.put(("gone", who))

    def _wake(self, reason: str) -> None:
        # the hot loop blocks on the data FIFO: deliver the event there, locally
        self.session.put(
            self._in_key,
            wire.encode(self.run_id, "fault", self.name, -1, 0.0, body=reason),
            allowed_destination=zenoh.Locality.SESSION_LOCAL,
        )
        with self._alive_cv:  # and a schedule still waiting for its peers
            self._wakes.append(reason)
            self._alive_cv.notify_all()

    def _report(self, exc: BaseException, *, step: int) -> None:
        body = codec.error_to_wire(exc)
        body.setdefault("step", step)
        self._reports.put(wire.encode(self.run_id, "report", self.name, step, 0.0, body=body))

    # -- main loop ----------------------------------------------------------------

    def serve(self) -> int:
        """Answer control calls until ``terminate`` or the orchestrator leaves.

        Returns
        -------
        int
            0 after a ``terminate`` call, 3 when the orchestrator vanished or never came.
        """
        started = time.monotonic()
        while True:
            try:
                item = self._control.get(timeout=0.5)
            except queue.Empty:
                if (
                    not self._orchestrator_seen
                    and self.wait_s is not None
                    and time.monotonic() - started > self.wait_s
                ):
                    log.error(
                        "%s: no orchestrator on run %r within %.0f s",
                        self.name,
                        self.run_id,
                        self.wait_s,
                    )
                    return 3
                continue
            if item[0] == "gone":
                if item[1] == keys.ORCHESTRATOR:
                    log.warning("%s: the orchestrator left run %r; exiting", self.name, self.run_id)
                    return 3
                continue
            query, env = item
            if self._handle(query, env):
                return 0

    def _reply(
        self, query: zenoh.Query, value: Any = None, error: BaseException | None = None
    ) -> None:
        body = {"ok": value} if error is None else {"error": codec.error_to_wire(error)}
        query.reply(
            query.key_expr, wire.encode(self.run_id, "reply", self.name, -1, 0.0, body=body)
        )

    def _handle(self, query: zenoh.Query, env: wire.Envelope) -> bool:
        """Run one control call; True when the process should exit."""
        body = env.body if isinstance(env.body, dict) else {}
        op = body.get("op")
        args = body.get("args") or {}
        comp = self.component
        try:
            if op == "describe":
                self._reply(query, codec.description_to_wire(comp.describe()))
            elif op == "ensemble":
                from orchestrator.transport.ensemble import Ensemble

                size = int(args["size"])
                self.component = (
                    self.factory() if size == 0 else Ensemble([self.factory() for _ in range(size)])
                )
                self._reset_stream()
                self._reply(query, size)
            elif op == "initialize":
                out = comp.initialize(args["setup"])
                self._reset_stream(dict(out))
                self._reply(query, dict(out))
            elif op == "step":
                out = comp.step(float(args["t"]), float(args["dt"]), args["inputs"])
                self._reset_stream(dict(out))
                self._reply(query, dict(out))
            elif op == "outputs":
                self._reply(query, self._last_outputs)
            elif op == "get_state":
                self._reply(query, comp.get_state())
            elif op == "set_state":
                comp.set_state(args["state"])
                self._reset_stream(args.get("outputs"))
                self._reply(query, None)
            elif op == "run":
                schedule = Schedule.from_wire(args)
                self._reply(query, "accepted")
                del query  # finalize the query now: the orchestrator is waiting on it
                # small per-step products: BLAS threads would only spin (see run.py)
                with threadpool_limits(limits=1, user_api="blas"):
                    self._run(schedule)
            elif op == "abort":
                self._reply(query, None)
            elif op == "terminate":
                comp.terminate()
                self._reply(query, None)
                return True
            else:
                raise ProtocolError(f"unknown control operation {op!r}")
        except PanelCosimError as exc:
            log.warning("%s: %s failed: %s", self.name, op, exc)
            self._reply(query, error=exc)
        except Exception as exc:  # a component bug must reach the orchestrator, not kill us
            log.exception("%s: %s raised", self.name, op)
            self._reply(query, error=exc)
        return False

    def _reset_stream(self, outputs: Mapping[str, np.ndarray] | None = None) -> None:
        """A new state: nothing of it published yet; drop leftovers of the old one."""
        self._published = None
        if outputs is not None:
            self._last_outputs = {k: np.asarray(v) for k, v in outputs.items()}
        while self._data.try_recv() is not None:
            pass
        for box in self._inboxes.values():
            while box.take() is not None:
                pass

    def _wait_for(self, names: tuple[str, ...], timeout: float) -> None:
        deadline = time.monotonic() + timeout
        with self._alive_cv:
            woken = len(self._wakes)
            while not all(n in self._alive for n in names):
                if len(self._wakes) > woken:
                    raise _Abort(self._wakes[-1])
                left = deadline - time.monotonic()
                if left <= 0:
                    missing = [n for n in names if n not in self._alive]
                    raise ComponentDiedError(
                        f"{missing} not reachable from {self.name!r}", component=self.name
                    )
                self._alive_cv.wait(left)

    def _recv(
        self,
        k: int,
        reads: Mapping[str, tuple[int, ...]],
        fast: wire.StepReader | None = None,
        payload: bytes | None = None,
        group: int = 0,
    ) -> dict[str, np.ndarray]:
        """The upstream outputs of step ``k`` (of ``group``, in a pipelined schedule);
        rejected messages are reported and skipped.

        ``payload``: a message already received (that ``fast`` did not accept).
        """
        while True:
            if payload is None:
                payload = self._next_payload(group if self._grouped else None)
                if fast is not None:
                    got = fast.read(payload, k)
                    if got is not None:
                        return got
            try:
                env = wire.decode(payload, run_id=self.run_id, kinds=("fields", "fault"))
                if env.kind == "fault":
                    raise _Abort(str(env.body))
                if (env.step, env.group) < (k, group) and env.sender == self.upstream:
                    log.debug(
                        "%s: dropped stale step %d group %d (waiting for %d group %d)",
                        self.name,
                        env.step,
                        env.group,
                        k,
                        group,
                    )
                    continue
                if env.sender != self.upstream:
                    raise ProtocolError(f"sender {env.sender!r} != {self.upstream!r} (expected)")
                wire.check_fields(env, reads, step=k, group=group)
                return {n: env.fields[n] for n in reads}
            except ProtocolError as exc:
                log.warning(
                    "%s: rejected a message on %s at step %d: %s", self.name, self._in_key, k, exc
                )
                self._report(exc, step=k)
            finally:
                payload = None

    def _publish(
        self,
        k: int,
        dt: float,
        outputs: Mapping[str, np.ndarray],
        send: tuple[str, ...] = (),
        group: int | None = None,
    ) -> None:
        if send:
            try:
                outputs = {n: outputs[n] for n in send}
            except KeyError as exc:
                raise ProtocolError(
                    f"schedule asks to send {exc.args[0]!r}, not an output"
                ) from None
        writer = self._writers.get(group)
        if writer is None or not self._put_step(writer, k, k * dt, outputs, group):
            # first message, or other names/shapes/dtypes: (re)build the layout
            if all(type(a) is np.ndarray and a.dtype == np.float64 for a in outputs.values()):
                shapes = {n: a.shape for n, a in outputs.items()}
                writer = self._writers[group] = wire.StepWriter(
                    self.run_id, self.name, shapes, group
                )
                self._put_step(writer, k, k * dt, outputs, group)
            else:
                self._pub.put(wire.encode_step(self.run_id, self.name, k, k * dt, outputs, group))
        if group is None:
            self._published = (k, ())

    def _put_step(
        self,
        writer: wire.StepWriter,
        k: int,
        t: float,
        outputs: Mapping[str, np.ndarray],
        group: int | None,
    ) -> bool:
        """Send ``writer``'s message of step ``k``: on zenoh, or into this sender's
        mailbox of ``group`` (ringing the doorbell if the receiver sleeps).
        False, with nothing sent, when ``outputs`` do not fit ``writer``."""
        if not self._use_mailbox:
            return self._pub.put_step(writer, k, t, outputs)
        box = self._outboxes.get(group)
        if box is None or box.size != writer.size:
            if box is not None:
                self._outboxes.pop(group).close()
            box = self._outboxes[group] = mailbox.MailboxWriter(
                mailbox.mailbox_path(self.run_id, self.name, group, token=self._use_mailbox),
                writer.size,
            )
        ring = box.write(writer, k, t, outputs)
        if ring is None:
            return False
        if ring:
            body = {"group": -1 if group is None else group}
            self._pub.put(wire.encode(self.run_id, "mailbox", self.name, k, t, body=body))
        return True

    def _next_payload(self, group: int | None) -> bytes:
        """The next upstream message (of ``group``): from zenoh, or in a mailbox
        schedule the next message in the upstream's mailbox, or whatever else
        arrives on zenoh (a fault wake-up, a stray message: the caller judges
        it); doorbells are consumed here."""
        if not self._use_mailbox:
            return self._data.recv().payload.to_bytes()
        box = self._inboxes.get(group)
        try_recv, now = self._data.try_recv, time.perf_counter
        deadline = now() + self._poll_s
        while True:
            if box is None:
                box = mailbox.MailboxReader.open(
                    mailbox.mailbox_path(self.run_id, self.upstream, group, token=self._use_mailbox)
                )
                if box is not None:
                    self._inboxes[group] = box
            if box is not None:
                msg = box.take()
                if msg is not None:
                    return msg
            sample = try_recv()
            if sample is None and now() >= deadline:
                if box is not None and box.replaced():  # the sender made a new one
                    box.close()
                    del self._inboxes[group]
                    box = None
                    continue
                # block until the doorbell (or a fault wake-up); unless a
                # message came in while the flag was being set
                if box is not None and box.sleep():
                    box.wake()
                    continue
                try:
                    sample = self._data.subscriber.recv()
                finally:
                    if box is not None:
                        box.wake()
                deadline = now() + self._poll_s
            if sample is not None:
                raw = sample.payload.to_bytes()
                if not self._is_doorbell(raw):
                    return raw
                continue
            _yield()

    def _is_doorbell(self, raw: bytes) -> bool:
        try:
            env = wire.decode(raw, run_id=self.run_id, kinds=("mailbox",))
        except ProtocolError:
            return False
        return env.sender == self.upstream

    def _close_mailboxes(self) -> None:
        for box in (*self._outboxes.values(), *self._inboxes.values()):
            try:
                box.close()
            except Exception:  # already unmapped
                pass
        self._outboxes.clear()
        self._inboxes.clear()

    def _run(self, s: Schedule) -> None:
        self._step_now = s.k0
        if s.mailbox != self._use_mailbox:
            self._close_mailboxes()  # another run's token: other files
        self._use_mailbox = s.mailbox
        self._grouped = bool(s.groups)
        batch = _RecordBatch(self, s) if s.role == LEADER and s.record else None
        # the loop makes no reference cycles; a collection pass in the middle of
        # a round trip would only add latency (gen-2 passes take milliseconds)
        gc_was_enabled = gc.isenabled()
        gc.disable()
        try:
            self._wait_for((self.upstream, keys.ORCHESTRATOR), timeout=30.0)
            if s.groups:
                self._steps_grouped(s, batch)
            else:
                self._steps(s, batch)
        except _Abort as exc:
            log.warning("%s: schedule ended at step %d: %s", self.name, self._step_now, exc)
        except Exception as exc:
            log.warning("%s: failed at step %d: %s", self.name, self._step_now, exc)
            if batch is not None:
                batch.flush(final=True)
                batch = None
            self._report(exc, step=self._step_now)
        finally:
            if batch is not None:
                batch.flush(final=True)
            if gc_was_enabled:
                gc.enable()

    def _steps(self, s: Schedule, batch: _RecordBatch | None) -> None:
        """The steps of a schedule, the whole component in one message per step."""
        comp = self.component
        if s.role == LEADER and self._published != (s.k0, ()):
            if self._last_outputs is None:
                raise ProtocolError("run before initialize: no outputs at the first step")
            self._publish(s.k0, s.dt, self._last_outputs, s.send)
        fast = wire.StepReader(self.run_id, self.upstream, s.reads)
        read, recv = fast.read, self._data.recv
        mail = self._next_payload if s.mailbox else None
        used = self._used_outputs(s)
        step = comp.step if used is None else functools.partial(comp.step, outputs=used)
        try:
            for k in range(s.k0, s.k0 + s.n_steps):
                self._step_now = k
                # the fast path inline: the expected message, checked by its bytes
                payload = mail(None) if mail else recv().payload.to_bytes()
                inputs = read(payload, k)
                if inputs is None:
                    inputs = self._recv(k, s.reads, fast, payload)
                out = step(k * s.dt, s.dt, inputs)
                self._publish(k + 1 if s.role == LEADER else k, s.dt, out, s.send)
                self._last_outputs = out
                if batch is not None:
                    batch.add(k + 1, out)
        finally:
            if used is not None and self._last_outputs is not None:
                # the whole outputs of the state reached (the last step's bits)
                try:
                    self._last_outputs = comp.outputs()
                except Exception:  # the schedule's own error (if any) goes on
                    log.exception("%s: outputs after the schedule", self.name)

    def _used_outputs(self, s: Schedule) -> tuple[str, ...] | None:
        """The outputs a schedule uses (sent and recorded), for an ensemble
        that can skip the others (:attr:`Ensemble.selects_outputs`); else None."""
        if not s.send or not getattr(self.component, "selects_outputs", False):
            return None
        return tuple(dict.fromkeys((*s.send, *s.record)))

    def _steps_grouped(self, s: Schedule, batch: _RecordBatch | None) -> None:
        """The steps of a pipelined schedule: each step group by group, in order.

        The leader publishes every group at ``k0``; then both sides take the
        groups round-robin, so while one side steps group g the other works on
        group g - 1. Each member's arithmetic is that of the whole ensemble.
        A step is recorded (and counts as published) once its last group is done.

        The outputs of the ensemble (``outputs``) stay those of ``k0`` until
        the schedule has completed. If it fails or is aborted part-way, the
        members' states are mixed (the groups before the failing one have
        advanced a step more than the others) and nothing counts as
        published: another schedule needs a consistent state from
        ``set_state`` first.
        """
        from orchestrator.transport.ensemble import Ensemble

        comp = self.component
        if not isinstance(comp, Ensemble):
            raise ProtocolError("a schedule with groups needs an ensemble ('ensemble' call)")
        if sum(s.groups) != comp.size:
            raise ProtocolError(
                f"schedule groups {list(s.groups)} do not split the ensemble of {comp.size}"
            )
        bad = {n: v for n, v in s.reads.items() if not v or v[0] != comp.size}
        if bad:
            raise ProtocolError(f"schedule reads {bad} have no leading axis of {comp.size}")
        bounds = np.cumsum((0, *s.groups)).tolist()
        spans = list(zip(bounds[:-1], bounds[1:], strict=True))
        parts = [comp.group(a, b) for a, b in spans]
        reads = [{n: (b - a, *v[1:]) for n, v in s.reads.items()} for a, b in spans]
        readers = [
            wire.StepReader(self.run_id, self.upstream, r, group=g) for g, r in enumerate(reads)
        ]
        leader = s.role == LEADER
        if leader and self._published != (s.k0, s.groups):
            if self._last_outputs is None:
                raise ProtocolError("run before initialize: no outputs at the first step")
            for g, (a, b) in enumerate(spans):
                self._publish(
                    s.k0, s.dt, {n: v[a:b] for n, v in self._last_outputs.items()}, s.send, g
                )
            self._published = (s.k0, s.groups)
        last: list[Fields] = [{} for _ in spans]
        recv = self._data.recv
        mail = self._next_payload if s.mailbox else None
        used = self._used_outputs(s)
        steps = [p.step if used is None else functools.partial(p.step, outputs=used) for p in parts]
        try:
            for k in range(s.k0, s.k0 + s.n_steps):
                self._step_now = k
                out_k = k + 1 if leader else k
                for g, step in enumerate(steps):
                    payload = mail(g) if mail else recv().payload.to_bytes()
                    inputs = readers[g].read(payload, k)
                    if inputs is None:
                        inputs = self._recv(k, reads[g], readers[g], payload, group=g)
                    out = step(k * s.dt, s.dt, inputs)
                    self._publish(out_k, s.dt, out, s.send, g)
                    last[g] = out
                if batch is not None:
                    batch.add_groups(k + 1, last, spans)
        except BaseException:
            # the groups stopped at different steps: no step is wholly published
            self._published = None
            raise
        if s.n_steps:
            if used is not None:  # the whole outputs of the state reached
                self._last_outputs = comp.outputs()
            else:
                self._last_outputs = {n: np.concatenate([o[n] for o in last]) for n in last[0]}
            if leader:
                self._published = (s.k0 + s.n_steps, s.groups)

    def close(self) -> None:
        """Undeclare everything (the session stays open) and remove this
        component's mailboxes."""
        self._close_mailboxes()
        for entity in (
            self._token,
            self._live_sub,
            self._queryable,
            self._pub,
            self._reports,
            self._data,
        ):
            try:
                entity.undeclare()
            except Exception:  # already gone with the session
                pass


class _RecordBatch:
    """The leader's recorded outputs, sent to the orchestrator in batches.

    A batch is one ``fields`` message on ``record/<name>`` whose header step is
    the first step in it and whose arrays are stacked on a new leading axis
    (steps). ``body = {"count": K, "final": bool, "k0": k0}``; ``final`` marks
    the last batch of a schedule (sent also when the schedule ends early),
    ``k0`` the schedule (its first step) the batch belongs to.

    The rows are copied into buffers of ``record_max`` rows allocated at the
    first step, so a step costs one small copy per field and a batch one encode
    (no per-row arrays, no stacking).
    """

    def __init__(self, host: ComponentHost, s: Schedule) -> None:
        self.host = host
        self.s = s
        self.first: int | None = None
        self.count = 0
        self.bufs: dict[str, np.ndarray] | None = None
        self.since = time.monotonic()

    def _row(self, k: int, shapes: Mapping[str, tuple[tuple[int, ...], np.dtype]]) -> int:
        """Open row ``count`` for step ``k`` (the buffers: at the first step)."""
        if self.count == 0:
            self.first = k
            self.since = time.monotonic()
            if self.bufs is None:
                self.bufs = {
                    n: np.empty((max(self.s.record_max, 1), *shape), dtype)
                    for n, (shape, dtype) in shapes.items()
                }
        return self.count

    def add(self, k: int, out: Mapping[str, np.ndarray]) -> None:
        shapes = {}
        if self.bufs is None:
            shapes = {n: (np.shape(out[n]), np.asarray(out[n]).dtype) for n in self.s.record}
        i = self._row(k, shapes)
        for n, buf in self.bufs.items():
            buf[i] = out[n]
        self._added()

    def add_groups(self, k: int, outs: list[Fields], spans: list[tuple[int, int]]) -> None:
        """:meth:`add` of a step whose outputs come per group (rows ``a:b`` of the ensemble)."""
        shapes = {}
        if self.bufs is None:
            for n in self.s.record:
                a = np.asarray(outs[0][n])
                shapes[n] = ((spans[-1][1], *a.shape[1:]), a.dtype)
        i = self._row(k, shapes)
        for n, buf in self.bufs.items():
            row = buf[i]
            for (a, b), out in zip(spans, outs, strict=True):
                row[a:b] = out[n]
        self._added()

    def _added(self) -> None:
        self.count += 1
        if self.count >= self.s.record_max or (
            time.monotonic() - self.since >= self.s.record_interval_s
        ):
            self.flush(final=False)

    def flush(self, *, final: bool) -> None:
        if not self.count and not final:
            return
        first = self.first if self.first is not None else -1
        stacked = (
            {n: buf[: self.count] for n, buf in self.bufs.items()}
            if self.count and self.bufs is not None
            else {}
        )
        msg = wire.encode(
            self.host.run_id,
            "fields",
            self.host.name,
            first,
            first * self.s.dt,
            fields=stacked,
            body={"count": self.count, "final": final, "k0": self.s.k0},
        )
        self.host._records.put(msg)
        self.first, self.count = None, 0
