"""Distributed runs: the orchestrator drives component processes over zenoh.

The orchestrator keeps the coupling scheme but not the data path. It hands
each component a schedule (a range of steps of the loose scheme); the fields
then flow component to component, structure -> fluid -> structure, one round
trip per step. The orchestrator subscribes to what it records (the
structure's outputs) and to the liveliness tokens of the processes:

* :class:`Cluster` opens the orchestrator's session, spawns the components
  placed ``where = "spawn"``, finds those ``where = "remote"``, waits for all
  of them (with a timeout and a message saying what to start), and owns their
  lifetime;
* :class:`StreamingLooseScheme` is the loose scheme of
  :mod:`orchestrator.scheme` with the steps streamed: it hands out schedules
  that end at the run's checkpoint boundaries, then returns the structure's
  published kinematics step by step. Same calls, same inputs, same order as
  the in-process :class:`~orchestrator.scheme.LooseScheme`, so the results are
  bit for bit the same;
* :func:`run_distributed` is :func:`orchestrator.run.run` with the components
  behind zenoh: same recorder, checkpoints, summary and error handling.

A component that dies (SIGKILL) loses its liveliness token at once; one that
hangs (SIGSTOP) loses it when its transport lease expires (``lease_s``, 1 s by
default). Either wakes the waiting orchestrator with a
:class:`~components.errors.ComponentDiedError` naming the component and the
last completed step; the recorder keeps every step received until then.
"""

from __future__ import annotations

import logging
import os
import secrets
import shutil
import tempfile
import threading
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from components.contract import Fields
from components.errors import (
    ComponentDiedError,
    NonFiniteError,
    PanelCosimError,
    ProtocolError,
    SetupError,
    SimulationError,
)
from orchestrator.scheme import CouplingScheme
from orchestrator.transport import codec, keys, mailbox, wire
from orchestrator.transport.host import FOLLOWER, LEADER, SHM_MIN_BYTES, Schedule
from orchestrator.transport.launch import Spawned
from orchestrator.transport.remote import Liveliness, RemoteComponent
from orchestrator.transport.session import (
    LOW_LATENCY_MAX_BYTES,
    SessionSettings,
    TlsSettings,
    free_tcp_port,
    loopback_endpoint,
    open_session,
)

log = logging.getLogger(__name__)

COMPONENTS = ("structure", "fluid")
"""The components of a coupled run, in the order the data flows."""
UPSTREAM = {"structure": "fluid", "fluid": "structure"}
"""Whose outputs each component reads."""
FLUID_READS = ("w", "dwdx", "dwdt")
"""The structure's kinematic fields a fluid may read. The structure publishes
each step exactly those the fluid declares in its ``describe`` reads
(piston theory: ``dwdx`` and ``dwdt``; see :func:`fluid_reads`)."""
SPAWN_START_S = 60.0
"""Least time a spawned process is given to join, s."""
RECORD = ("q", "qdot")
"""Structure outputs the orchestrator records (the modal state; probes follow from it)."""
STRUCTURE_READS = ("p",)


class StepProtocolError(ProtocolError, SimulationError):
    """A protocol violation during the steps: a :class:`ProtocolError` (exit code 3)
    that is also a :class:`SimulationError`, so the run's record is closed properly."""


def _placement(case: Any, name: str) -> Any:
    return getattr(case.components, name)


def _tls(placement: Any) -> TlsSettings | None:
    tls = placement.tls
    if tls is None:
        return None
    return TlsSettings(
        root_ca=tls.root_ca,
        certificate=tls.certificate,
        private_key=tls.private_key,
        mutual=bool(getattr(tls, "mutual", False)),
        verify_name_on_connect=bool(getattr(tls, "verify_name_on_connect", True)),
    )


def is_distributed(case: Any) -> bool:
    """True when a component of ``case`` runs in its own process."""
    return any(_placement(case, n).where in ("spawn", "remote") for n in COMPONENTS)


def run_id_of(case: Any, override: str | None = None) -> str:
    """The run id: ``override``, else ``[transport] run_id``, else a fresh one
    (only allowed when no component is remote: a remote process must know it)."""
    rid = override or case.transport.run_id
    if rid is None:
        remote = [n for n in COMPONENTS if _placement(case, n).where == "remote"]
        if remote:
            raise SetupError(
                "transport.run_id",
                f"is required when a component is remote ({', '.join(remote)}): the process "
                "started by hand must be told which run to join",
            )
        rid = keys.new_run_id()
    return keys.check_name("transport.run_id", rid)


def component_settings(
    case: Any,
    name: str,
    *,
    listen: tuple[str, ...] | None = None,
    connect_extra: tuple[str, ...] = (),
) -> SessionSettings:
    """Session settings of component ``name`` from its placement.

    The component listens on its ``endpoints`` (or ``listen``) and connects to
    its ``connect`` list, to the listen endpoints of the other remote
    components of the case and to the router, if any.
    """
    p = _placement(case, name)
    own = tuple(listen if listen is not None else p.endpoints)
    others: list[str] = []
    for other in COMPONENTS:
        q = _placement(case, other)
        if other != name and q.where == "remote":
            others.extend(q.endpoints)
    connect = tuple(dict.fromkeys((*p.connect, *others, *connect_extra)))
    return SessionSettings(
        listen=own,
        connect=tuple(c for c in connect if c not in own),
        router=p.router,
        lease_s=p.lease_s,
        tls=_tls(p),
        access_control=p.access_control,
        low_latency=case.transport.low_latency is True,
    )


@dataclass
class _Member:
    name: str
    where: str
    timeout_s: float
    spawned: Spawned | None = None
    listen: tuple[str, ...] = ()


class Cluster:
    """The component processes of one run and the orchestrator's session.

    Use :meth:`start`; always :meth:`close` (or use it as a context manager),
    which ends every spawned process.

    Parameters
    ----------
    case : Case
        The validated case (placements under ``[components.*]``).
    run_id : str, optional
        Overrides ``[transport] run_id``.
    log_dir : Path, optional
        Where spawned processes write ``<name>.log`` (default: a temp dir).
    factory : str, optional
        ``module:function`` building a spawned process's component as
        ``function(case, name)`` (default: :func:`orchestrator.assembly.make_component`).
    low_latency : bool, optional
        Zenoh's low-latency transport for every process of the run; default:
        on only for ``[transport] low_latency = true``. :func:`run_distributed`
        passes :func:`low_latency_for` the case (``"auto"`` resolved); keep it
        off for an ensemble (its messages are too large).

    Attributes
    ----------
    mailbox : bool
        Step messages go through same-host mailboxes (:func:`mailbox_for` the
        case): with ``mailbox = "auto"`` those of
        :data:`~orchestrator.transport.host.SHM_MIN_BYTES` or more
        (ensembles), with ``true`` every one.
    """

    def __init__(
        self,
        case: Any,
        *,
        run_id: str | None = None,
        log_dir: Path | None = None,
        factory: str | None = None,
        low_latency: bool | None = None,
    ) -> None:
        self.factory = factory
        self.low_latency = (
            case.transport.low_latency is True if low_latency is None else bool(low_latency)
        )
        self.case = case
        self.run_id = run_id_of(case, run_id)
        self.mailbox = mailbox_for(case)
        self._mailbox_all = case.transport.mailbox is True
        # the mailbox files' name of this run (a second run given the same
        # run id, at the same time, gets other files)
        self.mailbox_token = secrets.token_hex(4) if self.mailbox else ""
        self.members = {
            n: _Member(n, _placement(case, n).where, _placement(case, n).timeout_s)
            for n in COMPONENTS
        }
        for m in self.members.values():
            if m.where not in ("spawn", "remote"):
                raise SetupError(
                    f"components.{m.name}.where",
                    f"{m.where!r}: a distributed run needs both components 'spawn' or 'remote'",
                )
            p = _placement(case, m.name)
            if m.where == "remote" and not p.endpoints and not p.router:
                raise SetupError(
                    f"components.{m.name}.endpoints",
                    "is required when where = 'remote' (the endpoints the process listens "
                    "on), unless it joins through a router",
                )
        self._own_log_dir = log_dir is None  # removed at close when every process exited cleanly
        self.log_dir = (
            Path(log_dir) if log_dir is not None else Path(tempfile.mkdtemp(prefix="panelcosim-"))
        )
        self.session: zenoh.Session | None = None
        self.liveliness: Liveliness | None = None
        self.handles: dict[str, RemoteComponent] = {}
        self._case_file: str | None = None
        self._token = None
        self._data = None
        self._reports = None
        self._last_step = 0
        self._pending: deque[tuple[int, Fields]] = deque()
        self._final_seen = False
        self._k0 = 0  # the first step of the current schedule
        self._failure: BaseException | None = None
        self._last_progress = time.monotonic()
        self.stall_s = max(m.timeout_s for m in self.members.values())
        self._ticker: threading.Thread | None = None
        self._closed = threading.Event()
        self._hung = False
        self.detected_at: float | None = None

    # -- start --------------------------------------------------------------------

    def _orchestrator_settings(self) -> SessionSettings:
        spawn = [m for m in self.members.values() if m.where == "spawn"]
        remote = [m for m in self.members.values() if m.where == "remote"]
        first = _placement(self.case, COMPONENTS[0])
        use_tls = any(_placement(self.case, n).tls is not None for n in COMPONENTS)

        def auto() -> str:
            # a loopback endpoint on a free port; TLS needs a name the certificate has
            port = free_tcp_port()
            return f"tls/localhost:{port}" if use_tls else loopback_endpoint(port)

        listen: tuple[str, ...] = ()
        if spawn:
            listen = (auto(),)
        for m in spawn:
            p = _placement(self.case, m.name)
            m.listen = tuple(p.endpoints) or (auto(),)
        for m in remote:
            m.listen = tuple(_placement(self.case, m.name).endpoints)
        connect = tuple(ep for m in remote for ep in m.listen)
        router = next(
            (
                _placement(self.case, n).router
                for n in COMPONENTS
                if _placement(self.case, n).router
            ),
            None,
        )
        tls = next(
            (_tls(_placement(self.case, n)) for n in COMPONENTS if _placement(self.case, n).tls),
            None,
        )
        acl = next(
            (
                _placement(self.case, n).access_control
                for n in COMPONENTS
                if _placement(self.case, n).access_control
            ),
            None,
        )
        return SessionSettings(
            listen=listen,
            connect=connect,
            router=router,
            lease_s=first.lease_s,
            tls=tls,
            access_control=acl,
            low_latency=self.low_latency,
        )

    def start(self) -> Cluster:
        """Open the session, spawn or find the components and wait for them.

        Raises
        ------
        SetupError
            Bad transport settings.
        ComponentDiedError
            A component did not join within its ``timeout_s``; the message says
            which, where it was expected and how to start it.
        """
        settings = self._orchestrator_settings()
        self.session = open_session(settings)
        s = self.session
        rid = self.run_id
        self.liveliness = Liveliness(s, rid, on_lost=self._on_lost)
        self._data_key = keys.record(rid, "structure")
        self._data = s.declare_subscriber(self._data_key, zenoh.handlers.FifoChannel(1 << 16))
        self._reports = s.declare_subscriber(keys.report_all(rid), self._on_report)
        self._token = s.liveliness().declare_token(keys.alive(rid, keys.ORCHESTRATOR))
        orch_ep = settings.listen
        spawned = [m for m in self.members.values() if m.where == "spawn"]
        if spawned:
            fd, self._case_file = tempfile.mkstemp(prefix="case-", suffix=".toml", dir=self.log_dir)
            with os.fdopen(fd, "w") as f:
                f.write(self.case.source_text)
        for m in spawned:
            others = tuple(ep for o in self.members.values() if o is not m for ep in o.listen)
            cs = component_settings(
                self.case, m.name, listen=m.listen, connect_extra=(*orch_ep, *others)
            )
            argv = [
                self._case_file,
                "--base-dir",
                str(self.case.base_dir),
                "--run-id",
                rid,
                "--lease",
                repr(cs.lease_s),
                "--wait",
                repr(max(m.timeout_s, 10.0) + 30.0),
                "--poll-us",
                repr(self.case.transport.poll_us),
                "--low-latency" if self.low_latency else "--no-low-latency",
                "--listen",
                *cs.listen,
                "--connect",
                *cs.connect,
            ]
            if self.factory:
                argv += ["--factory", self.factory]
            m.spawned = Spawned(m.name, argv, self.log_dir / f"{m.name}.log")
        # a spawned process that fails exits and is reported at once, so its start
        # (imports, ROM build on a busy machine) may take longer than timeout_s
        timeout = max(
            m.timeout_s if m.where == "remote" else max(m.timeout_s, SPAWN_START_S)
            for m in self.members.values()
        )
        missing = self.liveliness.wait_for(tuple(self.members), timeout, check=self._check_spawned)
        if missing:
            raise ComponentDiedError(self._missing_message(missing, timeout), component=missing[0])
        for name, m in self.members.items():
            self.handles[name] = RemoteComponent(
                s, rid, name, self.liveliness, timeout_s=m.timeout_s
            )
        self._ticker = threading.Thread(target=self._tick, name="panelcosim-ticker", daemon=True)
        self._ticker.start()
        return self

    def _check_spawned(self) -> None:
        for m in self.members.values():
            if m.spawned is not None and m.spawned.exit_code() is not None:
                tail = m.spawned.log_tail()
                raise ComponentDiedError(
                    f"the spawned process exited with code {m.spawned.exit_code()} before joining "
                    f"run {self.run_id!r}"
                    + (f"; its log ({m.spawned.log_path}) ends:\n{tail}" if tail else ""),
                    component=m.name,
                )

    def _missing_message(self, missing: list[str], timeout: float) -> str:
        parts = []
        for name in missing:
            m = self.members[name]
            if m.where == "remote":
                parts.append(
                    f"{name!r} (remote, expected on "
                    f"{', '.join(m.listen) or 'router ' + str(_placement(self.case, name).router)}"
                    "; start it with "
                    f"`panel-cosim serve {name} <case.toml> --run-id {self.run_id}`)"
                )
            else:
                parts.append(f"{name!r} (spawned, log {self.log_dir / (name + '.log')})")
        hint = ""
        if any(_placement(self.case, n).tls is not None for n in missing):
            # a TLS refusal looks like an absent process from here
            hint = (
                "; if it is running, it is not reachable: check that its certificate is signed "
                "by the root_ca of the others and names its host (and theirs by its root_ca)"
            )
        return (
            f"component(s) {', '.join(parts)} did not join run {self.run_id!r} within "
            f"{timeout:g} s{hint}"
        )

    # -- events (zenoh threads) ---------------------------------------------------

    def _on_lost(self, name: str) -> None:
        if self.detected_at is None:
            self.detected_at = time.monotonic()
        if self.session is not None and name in self.members:
            self.session.put(
                self._data_key,
                wire.encode(self.run_id, "fault", keys.ORCHESTRATOR, -1, 0.0, body=name),
                allowed_destination=zenoh.Locality.SESSION_LOCAL,
            )

    def _tick(self) -> None:
        # wakes the waiting loop twice a second, so that a run that stops making
        # progress while every process is alive (a hung step) is noticed
        tick = wire.encode(self.run_id, "fault", keys.ORCHESTRATOR, -1, 0.0, body={"tick": True})
        while not self._closed.wait(0.5):
            try:
                self.session.put(
                    self._data_key, tick, allowed_destination=zenoh.Locality.SESSION_LOCAL
                )
            except Exception:  # the session is closing
                return

    def _on_report(self, sample: zenoh.Sample) -> None:
        # forward to the waiting loop as is; it decodes and checks it
        self.session.put(
            self._data_key,
            sample.payload.to_bytes(),
            allowed_destination=zenoh.Locality.SESSION_LOCAL,
        )

    # -- streaming ------------------------------------------------------------------

    def start_schedule(
        self,
        k0: int,
        n_steps: int,
        dt: float,
        shapes: Mapping[str, Mapping[str, tuple[int, ...]]],
        record: tuple[str, ...] = RECORD,
        groups: tuple[int, ...] = (),
    ) -> None:
        """Hand the loose-scheme schedule of steps ``k0 .. k0 + n_steps - 1`` to both
        components: the fluid (follower) first, so it listens before the
        structure (leader) publishes step ``k0``. ``groups``: the sizes of the
        groups a pipelined ensemble is split into (see :class:`Schedule`)."""
        fluid, structure = self.handles["fluid"], self.handles["structure"]
        # "auto": mailboxes where zenoh's per-message cost outweighs the
        # message, ensembles' step messages (a single RC-19 run's are 14 kB);
        # true: every step message
        # (the largest group's message: the groups' rows of the stacked fields)
        share = max(groups) / sum(groups) if groups else 1.0
        largest = max(
            8 * sum(int(np.prod(v)) for v in shapes[n].values()) * share for n in COMPONENTS
        )
        use = self.mailbox and (self._mailbox_all or largest >= SHM_MIN_BYTES)
        use_mailbox = self.mailbox_token if use else ""
        self._final_seen = False
        self._k0 = int(k0)
        self._last_progress = time.monotonic()
        self._pending.clear()
        self._last_step = k0  # steps before k0 are done (a resumed run starts later)
        fluid.run(
            Schedule(
                k0,
                n_steps,
                dt,
                FOLLOWER,
                dict(shapes["fluid"]),
                send=STRUCTURE_READS,
                groups=tuple(groups),
                mailbox=use_mailbox,
            ).to_wire()
        )
        extra = {}
        if self.low_latency:
            # record batches under the low-latency message limit: rows of
            # q and qdot (8 bytes per modal coordinate each), half the limit
            row = 16 * self.case.rom.n_modes * max(1, sum(groups))
            extra["record_max"] = max(1, (LOW_LATENCY_MAX_BYTES // 2) // row)
        structure.run(
            Schedule(
                k0,
                n_steps,
                dt,
                LEADER,
                dict(shapes["structure"]),
                record=record,
                send=tuple(shapes["fluid"]),  # what the fluid reads, nothing more
                groups=tuple(groups),
                mailbox=use_mailbox,
                **extra,
            ).to_wire()
        )

    def _receive(self, dt: float, expect: Mapping[str, tuple[int, ...]]) -> None:
        """Block for the next record batch (or failure) and queue its steps."""
        assert self._data is not None
        done = self._last_step
        while True:
            sample = self._data.recv()
            try:
                env = wire.decode(
                    sample.payload.to_bytes(),
                    run_id=self.run_id,
                    kinds=("fields", "fault", "report"),
                )
            except ProtocolError as exc:
                raise StepProtocolError(
                    f"orchestrator rejected a message on {self._data_key}: {exc}",
                    step=done,
                    time=done * dt,
                ) from None
            if env.kind == "fault" and isinstance(env.body, dict):  # a tick
                idle = time.monotonic() - self._last_progress
                if idle > self.stall_s:
                    self._failure = self._hung_failure(idle, dt, expect)
                    return
                continue
            if env.kind == "fault":
                who = str(env.body)
                self._failure = ComponentDiedError(
                    "process died or stopped answering (its liveliness token vanished: "
                    "killed, crashed, or silent for longer than the lease)",
                    component=who,
                )
                if (
                    not self._final_seen
                    and who != "structure"
                    and self.liveliness.is_alive("structure")
                ):
                    self._drain_final(dt, expect)
                return
            if env.kind == "report":
                body = env.body if isinstance(env.body, dict) else {}
                err = codec.error_from_wire(body, env.sender)
                if not isinstance(err, SimulationError) or isinstance(err, ProtocolError):
                    text = str(body.get("message", err))
                    err = StepProtocolError(f"rejected a message: {text}", component=env.sender)
                self._failure = err
                self._collect_final(env.sender, dt, expect)
                return
            self._queue_batch(env, expect)
            if self._pending:
                self._last_progress = time.monotonic()
                return

    def _hung_failure(
        self, idle: float, dt: float, expect: Mapping[str, tuple[int, ...]]
    ) -> ComponentDiedError:
        """Every process is alive but no step completes: find out which one hangs.

        The structure is asked to abort its schedule (1 s); if it answers, it
        also sent its last record batch and the fluid is the one that hangs.
        """
        self._hung = True
        structure = self.handles["structure"]
        try:
            structure.call("abort", timeout=1.0)
            who = "fluid"
            if not self._final_seen:
                self._drain_final(dt, expect)
        except PanelCosimError:
            who = "structure"
        for h in self.handles.values():
            h.terminated = True  # a hung process answers no terminate either
        return ComponentDiedError(
            f"hung: no step completed for {idle:.1f} s although its process is alive "
            f"(timeout_s = {self.stall_s:g} s)",
            component=who,
        )

    def _collect_final(self, failed: str, dt: float, expect: Mapping[str, tuple[int, ...]]) -> None:
        """After a component reported a failure, take the leader's last record batch,
        so that every step completed before it is recorded (as in process). A
        failed leader sent it before its report; a waiting one is asked to abort."""
        if self._final_seen or not self.liveliness.is_alive("structure"):
            return
        if failed != "structure":
            try:
                self.handles["structure"].call("abort", timeout=1.0)
            except PanelCosimError as exc:
                log.debug("abort of the structure after a report: %s", exc)
                return
        self._drain_final(dt, expect)

    def _queue_batch(self, env: wire.Envelope, expect: Mapping[str, tuple[int, ...]]) -> None:
        body = env.body if isinstance(env.body, dict) else {}
        count = int(body.get("count", 0))
        if count == 0 and body.get("k0", self._k0) != self._k0:
            return  # the last schedule's final (empty) batch, which came after its last step
        if body.get("final"):
            self._final_seen = True  # the leader's schedule is over: nothing more will come
        if count == 0:
            return
        first = env.step
        nxt = self._last_step + 1 + len(self._pending)
        if first != nxt:
            raise StepProtocolError(
                f"record batch from {env.sender!r} starts at step {first} != {nxt} (expected)",
                step=self._last_step,
                component=env.sender,
            )
        stacked = {k: (count, *shape) for k, shape in expect.items()}
        try:
            wire.check_fields(env, stacked)
        except ProtocolError as exc:
            raise StepProtocolError(
                f"orchestrator rejected a record batch: {exc}",
                step=self._last_step,
                component=env.sender,
            ) from None
        for i in range(count):
            self._pending.append((first + i, {k: a[i] for k, a in env.fields.items()}))

    def _drain_final(self, dt: float, expect: Mapping[str, tuple[int, ...]]) -> None:
        """After a peer's death, take the surviving leader's last batches (what it
        completed is recorded) until its final batch, for at most 2 s."""
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            sample = self._data.try_recv()
            if sample is None:
                time.sleep(0.001)
                continue
            try:
                env = wire.decode(sample.payload.to_bytes(), run_id=self.run_id, kinds=("fields",))
                self._queue_batch(env, expect)
            except ProtocolError:
                continue
            if self._final_seen:
                return

    @property
    def queued_steps(self) -> int:
        """Recorded steps received and not yet taken by :meth:`next_outputs`."""
        return len(self._pending)

    def next_outputs(self, step: int, dt: float, expect: Mapping[str, tuple[int, ...]]) -> Fields:
        """The structure's recorded outputs at step ``step`` (after step ``step - 1``).

        Raises
        ------
        ComponentDiedError
            A process lost its liveliness token; names it and the last completed step.
        StepProtocolError
            A component rejected a message, or the structure sent a bad one.
        SimulationError
            A component failed its step (divergence, NaN); rebuilt from its report.
        """
        while not self._pending:
            if self._failure is not None:
                err = self._failure
                done = self._last_step
                if isinstance(err, SimulationError):
                    err.locate(done, done * dt, replace=True)
                raise err
            self._receive(dt, expect)
        k, fields = self._pending.popleft()
        if k != step:
            raise StepProtocolError(
                f"recorded step {k} != {step} (expected)",
                step=self._last_step,
                component="structure",
            )
        self._last_step = step
        return fields

    # -- end ------------------------------------------------------------------------

    def close(self) -> None:
        """Terminate the components, end the spawned processes, close the session.

        Every part runs even if one before it fails (logged): a session left
        open would keep this process from exiting (zenoh's callback threads).
        """
        self._closed.set()
        try:
            self._end_processes()
        finally:
            self._release()

    def _grace(self, name: str) -> float:
        """Seconds the spawned ``name`` gets to exit by itself before SIGTERM
        (:meth:`~orchestrator.transport.launch.Spawned.stop`; 0: SIGKILL at once)."""
        if self._hung or (self.liveliness is not None and name in self.liveliness.lost):
            return 0.0  # dead or stopped before the close: nothing to wait for
        h = self.handles.get(name)
        if h is not None and h.unanswered:
            return 0.1  # alive, but it did not answer terminate
        return 2.0  # it answered terminate (or was never asked): it is exiting

    def _end_processes(self) -> None:
        """Terminate every live component, then end the spawned processes."""
        if self._ticker is not None:
            self._ticker.join(2.0)
        if self.liveliness is not None:
            self.liveliness.closing = True
        if not self._hung:  # a hung process answers no call: do not wait for it
            for h in self.handles.values():
                try:
                    h.terminate()  # also ends a schedule still running
                except Exception:
                    log.exception("terminate of %r", h.name)
        graces = {m.name: self._grace(m.name) for m in self.members.values() if m.spawned}
        # the lost first: a stopped peer's open link would slow the others' exit
        for name in sorted(graces, key=graces.__getitem__):
            m = self.members[name]
            try:
                m.spawned.stop(grace_s=graces[name])
            except Exception:
                log.exception("could not end the spawned %s (pid %d)", m.name, m.spawned.pid)

    def _release(self) -> None:
        """Close the zenoh session and remove the run's files (case copy, mailboxes, logs)."""
        if self.liveliness is not None:
            self.liveliness.close()
        for ent in (self._token, self._reports, self._data):
            if ent is not None:
                try:
                    ent.undeclare()
                except Exception:
                    pass
        if self.session is not None:
            try:
                self.session.close()
            except Exception:
                pass
            self.session = None
        if self._case_file is not None:
            Path(self._case_file).unlink(missing_ok=True)
        if self.mailbox:  # those of a killed process too
            mailbox.remove_run(self.run_id, COMPONENTS, token=self.mailbox_token)
        spawned = [m.spawned for m in self.members.values() if m.spawned is not None]
        if self._own_log_dir and all(p.exit_code() == 0 for p in spawned):
            shutil.rmtree(self.log_dir, ignore_errors=True)
        elif spawned:
            log.info("logs of the spawned processes kept in %s", self.log_dir)

    def __enter__(self) -> Cluster:
        try:
            return self.start()
        except BaseException:
            self.close()  # __exit__ does not run when __enter__ raises
            raise

    def __exit__(self, *exc: Any) -> None:
        self.close()


class StreamingLooseScheme(CouplingScheme):
    """The loose scheme with the steps streamed between component processes.

    :meth:`advance` is called once per step as for
    :class:`~orchestrator.scheme.LooseScheme`; at a segment boundary it hands
    out the schedule of the next segment (up to the next checkpoint or the end),
    otherwise it only waits for the structure's next outputs. Between segments
    the components answer control calls (``get_state`` for checkpoints).

    Parameters
    ----------
    cluster : Cluster
        Started, with initialized components.
    kinematics : dict
        The structure's kinematics at the first step.
    n_steps : int
        Last step index (exclusive) of the run.
    segment : int
        Steps per schedule (the checkpoint interval; 0 = the whole run).
    groups : tuple of int
        Ensembles: the sizes of the groups of members in flight at once (a
        pipeline; see :class:`~orchestrator.transport.host.Schedule`); empty:
        one message per exchange. Every schedule ends with all groups at the
        same step, so checkpoints and results are those of an unsplit run.
    """

    name = "loose"

    def __init__(
        self,
        cluster: Cluster,
        kinematics: Fields,
        n_steps: int,
        segment: int = 0,
        groups: tuple[int, ...] = (),
    ) -> None:
        super().__init__(kinematics)
        self.cluster = cluster
        self.n_steps = int(n_steps)
        self.segment = int(segment)
        self.groups = tuple(int(g) for g in groups)
        self._segment_end: int | None = None
        self._step = 0
        s = cluster.handles["structure"].describe()
        f = cluster.handles["fluid"].describe()
        self._shapes = {
            "fluid": fluid_reads(f, s),
            "structure": {
                spec.name: spec.shape for spec in s.reads if spec.name in STRUCTURE_READS
            },
        }
        writes = {spec.name: spec.shape for spec in s.writes}
        self._expect = {name: writes[name] for name in RECORD if name in writes}

    def advance(self, step: int, t: float, dt: float) -> Fields:
        """As :meth:`CouplingScheme.advance`; ensemble states (B, n) are checked
        member by member, so a non-finite value names its member."""
        self._step = int(step)
        try:
            kin = self._advance(t, dt)
        except SimulationError as exc:
            exc.locate(step, t)  # e.g. a control call at a segment start has no step
            raise
        q, qdot = kin["q"], kin["qdot"]
        if not (np.isfinite(q).all() and np.isfinite(qdot).all()):
            bad = ""
            if q.ndim == 2:
                rows = ~(np.isfinite(q).all(axis=1) & np.isfinite(qdot).all(axis=1))
                bad = f" in ensemble member(s) {np.flatnonzero(rows).tolist()}"
            raise NonFiniteError(
                f"non-finite modal state after the step{bad} (NaN or inf in the load or the "
                "solution)",
                step=step,
                time=t,
                component="structure",
            )
        self.kinematics = kin
        self.stats["steps"] += 1
        return kin

    def _advance(self, t: float, dt: float) -> Fields:
        k = self._step
        if self._segment_end is None or k >= self._segment_end:
            end = (
                self.n_steps
                if self.segment <= 0
                else min(self.n_steps, (k // self.segment + 1) * self.segment)
            )
            self.cluster.start_schedule(k, end - k, dt, self._shapes, groups=self.groups)
            self._segment_end = end
        return self.cluster.next_outputs(k + 1, dt, self._expect)

    def get_state(self) -> dict[str, Any]:
        """As :class:`~orchestrator.scheme.LooseScheme`: the full kinematics the
        fluid gets next (fetched from the structure between segments), so a
        distributed checkpoint resumes in process too."""
        full = self.cluster.handles["structure"].outputs()
        if full is not None:
            self.kinematics = {k: np.array(v) for k, v in full.items()}
        return super().get_state()


def fluid_reads(fluid: Any, structure: Any) -> dict[str, tuple[int, ...]]:
    """The fields the structure sends the fluid each step, with their shapes:
    the reads the fluid declares in its description (``dwdx`` and ``dwdt`` for
    piston theory, which never looks at ``w``), in the fluid's order.

    Parameters
    ----------
    fluid, structure : Description
        The components' descriptions (after ``initialize``).

    Raises
    ------
    SetupError
        ``components.fluid``: the fluid reads a field the structure does not
        provide (not one of :data:`FLUID_READS`), or nothing;
        ``components.structure``: the structure does not write one the fluid reads.
    """
    reads = {spec.name: tuple(spec.shape) for spec in fluid.reads}
    unknown = [name for name in reads if name not in FLUID_READS]
    if unknown or not reads:
        raise SetupError(
            "components.fluid",
            f"the fluid reads {list(reads)}: it may read only the structure's kinematic "
            f"fields {list(FLUID_READS)}" + (f" ({unknown[0]!r} is not one)" if unknown else ""),
        )
    writes = {spec.name for spec in structure.writes}
    missing = [name for name in reads if name not in writes]
    if missing:
        raise SetupError(
            "components.structure",
            f"does not write {missing[0]!r}, which the fluid reads",
        )
    return reads


def low_latency_for(case: Any, n_nodes: int | None = None) -> bool:
    """Whether a single (not ensemble) run of ``case`` uses zenoh's low-latency
    transport: ``[transport] low_latency``, with ``"auto"`` resolved to on when
    every component is spawned on this host (no router, no extra ``connect``
    endpoints, not an FMU structure, whose state snapshots are large) and
    the messages fit.

    The largest messages of such a run carry the three kinematic fields
    (``n_nodes`` float64 each) and the modal state: the structure's step
    messages and its replies to ``initialize`` and ``outputs``; record batches
    are kept under the limit by the schedule.

    Raises
    ------
    SetupError
        ``low_latency = true`` with ``n_nodes`` too many for
        :data:`~orchestrator.transport.session.LOW_LATENCY_MAX_BYTES`.
    """
    wanted = case.transport.low_latency
    if wanted is False:
        return False
    if wanted == "auto":
        for name in COMPONENTS:
            p = _placement(case, name)
            if p.where != "spawn" or p.router or p.connect or p.fmu:
                return False
    if n_nodes is not None and not _fits_low_latency(n_nodes, case.rom.n_modes):
        if wanted == "auto":
            return False
        raise SetupError(
            "transport.low_latency",
            f"the {n_nodes} surface nodes make messages over zenoh's low-latency limit of "
            f"{LOW_LATENCY_MAX_BYTES} bytes; set it to false",
        )
    return True


def mailbox_for(case: Any) -> bool:
    """Whether the step messages of ``case``'s run may go through same-host
    mailboxes (:mod:`orchestrator.transport.mailbox`): ``[transport] mailbox``,
    with ``"auto"`` resolved to on when every component is spawned on this
    host (no router, no extra ``connect`` endpoints) and the host has
    ``/dev/shm`` and a C compiler. The orchestrator then uses them for step
    messages of :data:`~orchestrator.transport.host.SHM_MIN_BYTES` or more.

    Raises
    ------
    SetupError
        ``mailbox = true`` on a host without them.
    """
    wanted = case.transport.mailbox
    if wanted is False:
        return False
    for name in COMPONENTS:
        p = _placement(case, name)
        if p.where != "spawn" or p.router or p.connect:
            if wanted is True:  # the case check refuses it first
                raise SetupError("transport.mailbox", "needs every component where = 'spawn'")
            return False
    if not mailbox.available():
        if wanted is True:
            raise SetupError(
                "transport.mailbox",
                "this host has no /dev/shm or no C compiler for the mailboxes' "
                "memory ordering; set it to false or 'auto'",
            )
        return False
    return True


def _fits_low_latency(n_nodes: int, n_modes: int) -> bool:
    # the three kinematic fields, q and qdot, and the envelope, generously
    return 8 * (3 * n_nodes + 2 * n_modes) + 2048 <= LOW_LATENCY_MAX_BYTES


def assemble_distributed(case: Any, cluster: Cluster, *, rom: Any = None) -> Any:
    """Initialize the remote components as :func:`orchestrator.assembly.assemble`
    does the local ones; returns an :class:`~orchestrator.assembly.Assembly`
    whose components are :class:`RemoteComponent` handles and whose scheme is a
    :class:`StreamingLooseScheme`.

    The ROM is built here too (the same deterministic build as in the structure
    process): the recorder's probes and snapshots need its mode shapes.
    """
    from orchestrator.assembly import Assembly, fluid_setup, make_rom, structure_setup
    from orchestrator.probes import ProbeSet

    if case.scheme.kind != "loose":
        raise SetupError("scheme.kind", "a distributed run supports the 'loose' scheme only")
    if rom is None:
        rom = make_rom(case)
    structure, fluid = cluster.handles["structure"], cluster.handles["fluid"]
    if cluster.low_latency and not _fits_low_latency(rom.nodes.shape[0], rom.n_modes):
        raise SetupError(
            "transport.low_latency",
            f"{rom.nodes.shape[0]} surface nodes make messages over zenoh's low-latency "
            f"limit of {LOW_LATENCY_MAX_BYTES} bytes; set it to false",
        )
    d = structure.describe()
    nodes = d.nodes if d.nodes is not None else rom.nodes
    if not np.array_equal(np.asarray(nodes), rom.nodes):
        raise SetupError(
            "components.structure",
            "the structure process reports other surface nodes than the case's ROM",
        )
    static = fluid.initialize(fluid_setup(case, nodes))
    setup = structure_setup(case, static, rom.n_modes)
    kin0 = structure.initialize(setup)
    probes = ProbeSet.from_rom(
        rom, {"displacement": case.probes.displacement, "velocity": case.probes.velocity}
    )
    scheme = StreamingLooseScheme(cluster, kin0, case.time.n_steps, case.output.checkpoint_every)
    return Assembly(rom, structure, fluid, kin0, scheme, probes, setup["p_c"])


def run_distributed(
    case: Any,
    rundir: str | Path | None = None,
    *,
    run_id: str | None = None,
    factory: str | None = None,
) -> Any:
    """:func:`orchestrator.run.run` with the components in their own processes.

    Parameters
    ----------
    case : Case
        A case whose ``[components.structure]`` and ``[components.fluid]`` are
        ``where = "spawn"`` or ``"remote"``.
    rundir : str or Path, optional
        Output directory; default ``case.run_directory``.
    run_id : str, optional
        Overrides ``[transport] run_id``.
    factory : str, optional
        ``module:function`` for the spawned processes' components (see :class:`Cluster`).

    Returns
    -------
    orchestrator.run.Result

    Raises
    ------
    SetupError
        Bad input (nothing is written).
    ComponentDiedError
        A component did not join, died or hung; what was recorded is kept.
    StepProtocolError
        A message out of protocol during the run; what was recorded is kept.
    """
    from orchestrator.assembly import make_rom
    from orchestrator.run import start_run

    t_setup = time.perf_counter()
    rom = make_rom(case)
    cluster = Cluster(
        case,
        run_id=run_id,
        log_dir=None,
        factory=factory,
        low_latency=low_latency_for(case, rom.nodes.shape[0]),
    )
    try:
        cluster.start()
        asm = assemble_distributed(case, cluster, rom=rom)
        return start_run(case, asm, rundir, t_setup)
    finally:
        cluster.close()


def resume_distributed(
    rundir: str | Path, duration: float | None = None, *, run_id: str | None = None
) -> Any:
    """:func:`orchestrator.run.resume` for a run whose components are processes.

    The processes (spawned, or started by hand for ``remote``) are initialized
    as for a new run, then restored from the checkpoint: the structure gets its
    state and the kinematics it had published, and the steps go on from the
    checkpoint's step, bit for bit the uninterrupted run.

    Parameters
    ----------
    rundir : str or Path
        A run directory with a checkpoint.
    duration : float, optional
        A new total duration, s.
    run_id : str, optional
        Overrides ``[transport] run_id``.
    """
    from components.structure.romfile import load_rom
    from orchestrator import run as local
    from orchestrator.checkpoint import read_checkpoint

    rundir = Path(rundir)
    t_setup = time.perf_counter()
    case = local.load_run_case(rundir)
    if duration is not None:
        case = case.with_overrides(time={"duration": duration})
    ck = read_checkpoint(rundir / local.CHECKPOINT_FILE)
    if ck.step > case.time.n_steps:
        raise SetupError("time.duration", f"the checkpoint is at step {ck.step}, past the end")
    for name in COMPONENTS:
        if name not in ck.states:
            raise SetupError("rundir", f"the checkpoint has no state for {name!r}")
    rom = load_rom(rundir / "rom.h5")
    cluster = Cluster(case, run_id=run_id, low_latency=low_latency_for(case, rom.nodes.shape[0]))
    try:
        cluster.start()
        asm = assemble_distributed(case, cluster, rom=rom)
        asm.fluid.set_state(ck.states["fluid"])
        asm.structure.set_state(ck.states["structure"], outputs=ck.scheme["kinematics"])
        asm.scheme.set_state(ck.scheme)
        return local.continue_run(case, asm, rundir, ck, t_setup)
    finally:
        cluster.close()
