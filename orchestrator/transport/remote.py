"""The orchestrator side of a component process: control calls and liveliness.

:class:`Liveliness` follows the liveliness tokens of a run's processes and
turns a vanished token into a wake-up of whoever waits on a FIFO.
:class:`RemoteComponent` is a component behind zenoh: it implements the
contract (``describe``, ``initialize``, ``step``, ``get_state``,
``set_state``, ``terminate``) by control calls on the component's queryable,
each with a timeout and a liveliness check, and adds ``run`` (hand out a
schedule) and ``ensemble`` (turn the process into an ensemble of B cases).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import zenoh

from components.contract import Description, Fields, State
from components.errors import ComponentDiedError, ProtocolError
from orchestrator.transport import codec, keys, wire

log = logging.getLogger(__name__)


class Liveliness:
    """The set of live processes of a run, from their liveliness tokens.

    Parameters
    ----------
    session : zenoh.Session
    run_id : str
    on_lost : callable, optional
        ``on_lost(name)``, called from a zenoh thread when a process that was
        alive loses its token (killed, crashed, or silent past the lease).

    Attributes
    ----------
    lost : dict of str to float
        The processes whose token vanished before the run began to close
        (killed, crashed, stopped past the lease), with the time of the loss
        (monotonic s). Tokens that vanish once ``closing`` is set (a process
        exiting after ``terminate``) are not counted.
    closing : bool
        Set when the orchestrator starts to end the processes.
    """

    def __init__(
        self, session: zenoh.Session, run_id: str, on_lost: Callable[[str], None] | None = None
    ) -> None:
        self._alive: set[str] = set()
        self.lost: dict[str, float] = {}
        self.closing = False
        self._cv = threading.Condition()
        self._on_lost = on_lost
        self._sub = session.liveliness().declare_subscriber(
            keys.alive_all(run_id), self._on_sample, history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        who = keys.last_chunk(sample.key_expr)
        lost = False
        with self._cv:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(who)
            elif who in self._alive:
                self._alive.discard(who)
                if not self.closing:
                    self.lost[who] = time.monotonic()
                lost = True
            self._cv.notify_all()
        if lost:
            (log.debug if self.closing else log.warning)("liveliness token of %r dropped", who)
            if self._on_lost is not None:
                self._on_lost(who)

    def is_alive(self, name: str) -> bool:
        with self._cv:
            return name in self._alive

    def wait_for(
        self, names: tuple[str, ...], timeout: float, check: Callable[[], None] | None = None
    ) -> list[str]:
        """Wait until all ``names`` are alive; return those still missing at the timeout.

        ``check()`` is called every 0.1 s and may raise (e.g. a spawned process exited).
        """
        deadline = time.monotonic() + timeout
        with self._cv:
            while True:
                missing = [n for n in names if n not in self._alive]
                left = deadline - time.monotonic()
                if not missing or left <= 0:
                    return missing
                self._cv.wait(min(left, 0.1))
                if check is not None:
                    self._cv.release()
                    try:
                        check()
                    finally:
                        self._cv.acquire()

    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass


TERMINATE_S = 5.0
"""How long, in s, :meth:`RemoteComponent.terminate` waits for the reply."""
TERMINATE_AFTER_LOSS_S = 1.5
"""The same once a process of the run was lost (its liveliness token vanished
before the run began to close: killed, crashed, stopped)."""


class RemoteComponent:
    """A component served by a :class:`~orchestrator.transport.host.ComponentHost`.

    Parameters
    ----------
    session : zenoh.Session
    run_id : str
    name : str
        The component's name in the run.
    liveliness : Liveliness
        The run's liveliness view (a call fails fast when the component is gone).
    timeout_s : float
        Reply timeout of a control call, in s.
    """

    def __init__(
        self,
        session: zenoh.Session,
        run_id: str,
        name: str,
        liveliness: Liveliness,
        *,
        timeout_s: float = 10.0,
    ) -> None:
        self.session = session
        self.run_id = run_id
        self.name = name
        self.liveliness = liveliness
        self.timeout_s = timeout_s
        self._key = keys.rpc(run_id, name)
        self.terminated = False
        self.unanswered = False  # alive, yet no reply to terminate: to be ended by signal

    def call(
        self, op: str, args: Mapping[str, Any] | None = None, *, timeout: float | None = None
    ) -> Any:
        """One control call; returns the reply value.

        Raises
        ------
        ComponentDiedError
            The component is gone or did not answer within the timeout.
        PanelCosimError
            The error the component raised, rebuilt (same class where it is one
            of :mod:`components.errors`).
        """
        timeout = self.timeout_s if timeout is None else timeout
        if not self.liveliness.is_alive(self.name):
            raise ComponentDiedError(f"is not alive (cannot call {op!r})", component=self.name)
        payload = wire.encode(
            self.run_id,
            "request",
            keys.ORCHESTRATOR,
            -1,
            0.0,
            body={"op": op, "args": dict(args or {})},
        )
        replies = self.session.get(
            self._key,
            payload=payload,
            timeout=timeout,
            consolidation=zenoh.QueryConsolidation(zenoh.ConsolidationMode.NONE),
            target=zenoh.QueryTarget.ALL,
        )
        # zenoh ends the query at ``timeout`` (an error reply); this is the backstop
        deadline = time.monotonic() + timeout + 0.5
        gone: float | None = None  # when the token was first seen gone
        while True:
            try:
                reply = replies.try_recv()
            except zenoh.ZError:  # the query ended without a reply (the target is gone)
                time.sleep(0.05)  # let the liveliness news arrive, to name the cause
                if not self.liveliness.is_alive(self.name):
                    raise ComponentDiedError(f"died during {op!r}", component=self.name) from None
                raise ComponentDiedError(
                    f"the call {op!r} ended without a reply", component=self.name
                ) from None
            if reply is not None:
                break
            now = time.monotonic()
            if not self.liveliness.is_alive(self.name):
                # the reply of a process that exits at once (terminate) can be
                # handed over just after the news of its token's end
                gone = now if gone is None else gone
                if now - gone > 0.05:
                    raise ComponentDiedError(f"died during {op!r}", component=self.name)
            if now > deadline:
                raise ComponentDiedError(
                    f"no reply to {op!r} within {timeout:g} s", component=self.name
                )
            time.sleep(0.0005)
        sample = reply.ok
        if sample is not None:
            env = wire.decode(sample.payload.to_bytes(), run_id=self.run_id, kinds=("reply",))
        else:
            data = reply.err.payload.to_bytes()
            try:  # a component's own error reply (a request it could not decode)
                env = wire.decode(data, run_id=self.run_id, kinds=("reply",))
            except ProtocolError:  # zenoh's, e.g. its query timeout: no reply came
                text = data.decode(errors="replace")[:80]
                raise ComponentDiedError(
                    f"no reply to {op!r} within {timeout:g} s (zenoh: {text})",
                    component=self.name,
                ) from None
        body = env.body if isinstance(env.body, dict) else {}
        if "error" in body:
            raise codec.error_from_wire(body["error"], self.name)
        if "ok" not in body:
            raise ProtocolError(
                f"component {self.name!r}: reply to {op!r} has neither ok nor error"
            )
        return body["ok"]

    # -- the contract ------------------------------------------------------------

    def describe(self) -> Description:
        # not cached: a component's shapes may be known only after initialize
        return codec.description_from_wire(self.call("describe"))

    def initialize(self, setup: Mapping[str, Any]) -> Fields:
        out = self.call("initialize", {"setup": dict(setup)}, timeout=max(self.timeout_s, 60.0))
        return {k: np.asarray(v) for k, v in out.items()}

    def step(self, t: float, dt: float, inputs: Mapping[str, np.ndarray]) -> Fields:
        """One step by a control call (two messages): for tests and odd uses; a
        coupled run streams steps with :meth:`run` instead."""
        out = self.call("step", {"t": t, "dt": dt, "inputs": dict(inputs)})
        return {k: np.asarray(v) for k, v in out.items()}

    def get_state(self) -> State:
        return self.call("get_state")

    def set_state(self, state: State, outputs: Fields | None = None) -> None:
        """Restore a snapshot; ``outputs`` are the fields the component last
        published under that state (the leader republishes them to start a schedule)."""
        args: dict[str, Any] = {"state": state}
        if outputs is not None:
            args["outputs"] = dict(outputs)
        self.call("set_state", args)

    def terminate(self) -> None:
        """Ask the process to terminate its component and exit (best effort).

        A running schedule is ended first (the call wakes it). The reply is
        awaited :data:`TERMINATE_S` s, or :data:`TERMINATE_AFTER_LOSS_S` s once
        a process of the run was lost (:attr:`Liveliness.lost`): a survivor of
        a crash that does not answer at once is not waited on. An alive
        process that does not answer is logged and marked ``unanswered`` (its
        spawner then ends it by signal).
        """
        if self.terminated:
            return
        self.terminated = True
        self.liveliness.closing = True  # the tokens that vanish now are expected
        if not self.liveliness.is_alive(self.name):
            return
        timeout = TERMINATE_AFTER_LOSS_S if self.liveliness.lost else TERMINATE_S
        try:
            self.call("terminate", timeout=timeout)
        except ComponentDiedError as exc:
            if self.liveliness.is_alive(self.name):
                log.warning("%r did not answer terminate: %s", self.name, exc)
                self.unanswered = True
            # else it exited before its reply got out: what terminate asked for
        except Exception as exc:  # the run's own error matters more
            log.warning("terminate of %r failed: %s", self.name, exc)

    # -- beyond the contract -------------------------------------------------------

    def ensemble(self, size: int) -> None:
        """Rebuild the served component as an ensemble of ``size`` members (0: single)."""
        self.call("ensemble", {"size": int(size)}, timeout=max(self.timeout_s, 60.0))

    def outputs(self) -> Fields | None:
        """The fields the component last returned (from ``initialize`` or ``step``)."""
        out = self.call("outputs")
        return None if out is None else {k: np.asarray(v) for k, v in out.items()}

    def run(self, schedule: Mapping[str, Any]) -> None:
        """Hand out a schedule (returns once accepted; the steps stream on)."""
        self.call("run", schedule)
