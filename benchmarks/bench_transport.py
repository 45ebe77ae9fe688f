"""Distributed RC-19 step cost against a bare zenoh ping-pong, ensembles, fault detection.

    .venv/bin/python benchmarks/bench_transport.py [--steps 1000] [--repeat 12]
    .venv/bin/python benchmarks/bench_transport.py --ensembles-only [--repeat 12]
    .venv/bin/python benchmarks/bench_transport.py --faults-only

All figures come from one run on this machine, loopback only:

* ``floor``: a bare zenoh ping-pong between two Python processes, same session
  settings (``open_session``: zenoh runtime threads and zenoh's default shared
  memory included) and the same publisher as the transport
  (:class:`~orchestrator.transport.host.StepPublisher`: express, blocking,
  explicit shared memory for messages of 64 kB and more) and ``to_bytes()`` of
  each message, with payloads of exactly the sizes of a distributed RC-19 step
  (the structure's fields message out, the fluid's pressure message back). No
  encoding, no physics. Four of them: ``bare``, a blocking ``recv()`` on both
  sides (a plain zenoh subscriber: the issue's floor); ``zenoh shm off``, the
  same with ``transport/shared_memory/enabled = false`` (what a peer without
  shared memory gets); ``polling recv``, the components'
  :class:`~orchestrator.transport.host.StepSubscriber` (polls 1 ms, then
  blocks); ``polling + low latency``, that and zenoh's low-latency transport.
* ``distributed``: per-step wall time of the RC-19 case with both components
  spawned (one round trip per step: structure -> fluid -> structure; the
  orchestrator only takes batched records), in three transport modes:
  ``[transport] poll_us = 0, low_latency = false`` (blocking), ``low_latency =
  false`` (polling) and the default (polling, and ``low_latency = "auto"``,
  which is on for this run); a fourth, ``[transport] mailbox = true``, puts
  the step messages in same-host shared-memory mailboxes (zenoh only rings
  doorbells) and is divided by the low-latency floor, the fastest zenoh
  ping-pong. Each mode is divided by its own floor (the same
  waiting and transport) and by the bare floor; the ratio is the median over
  the interleaved pairs. Target: <= 1.3 x floor. The ``lower bound`` lines are
  (floor + in-process step) / floor: the structure's and the fluid's steps are
  both on the critical path of every round trip.
* ``run_distributed``: the same through the whole ``panel-cosim run`` path
  (recorder, probes), loop time per step, and the orchestrator's CPU per step.
* ``in-process``: the same steps in one process, for scale.
* ``ensemble B``: per case-step cost with B cases per exchange (B = 1, 8, 64),
  same processes, stacked payloads (low latency off: the messages are too
  large for it). Target at 64: <= 15 us. Under it: the polling
  ping-pong floor of the B-case payloads and the same batched steps in one
  process, per case-step (their sum bounds the unpipelined ensemble from
  below). At B = 64 the ensemble also runs pipelined, split into G = 2 and 4
  groups in flight at once (``run_ensemble(groups=G)``): G = 1, 2, 4 blocks
  are interleaved ``--repeat`` times on three clusters (each block is one
  schedule, so the idle clusters stand still); the ratio against G = 1 is the
  median over the rounds. These run with the default ``[transport] mailbox =
  "auto"``: the step messages (64 kB and more) go through same-host
  shared-memory mailboxes (:mod:`orchestrator.transport.mailbox`); a fourth
  cluster, G = 2 with ``mailbox = false`` (the step messages as zenoh
  samples), is interleaved with them for the ratio. ``--ensembles-only`` runs
  just these lines.
* ``cpu``: CPU time per round trip / step of each process (all its threads,
  zenoh's included), over the same interleaved blocks (a polling process
  counts its polling).
* ``detection``: time from SIGKILL / SIGSTOP of the fluid process (and
  SIGKILL of the structure) to the orchestrator's fault (liveliness token
  gone; lease 1 s for the stop). Target: <= 2 s. ``run over``: to the end of
  the clean-up (the survivor terminated, both processes reaped, the session
  closed).

Floor and distributed blocks of every mode are interleaved ``--repeat``
times; a ratio is the median over the pairs (each pair ran under about the
same load on this shared machine), with the best pair also shown.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orchestrator.transport import wire  # noqa: E402
from orchestrator.transport.host import POLL_S, StepPublisher, StepSubscriber  # noqa: E402
from orchestrator.transport.session import (  # noqa: E402
    SessionSettings,
    free_tcp_port,
    loopback_endpoint,
    open_session,
    peer_settings,
)

N_NODES, N_MODES = 861, 15


def _cpu_s(pid: int) -> float:
    """CPU time (user + system, all threads) of process ``pid`` so far, in s (Linux)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


class CpuMeter:
    """CPU time per step of a few processes over the blocks it is wrapped around."""

    def __init__(self, pids: dict[str, int]) -> None:
        self.pids = pids
        self.total = dict.fromkeys(pids, 0.0)
        self.steps = 0

    def block(self, run, n: int) -> float:
        before = {k: _cpu_s(p) for k, p in self.pids.items()}
        per = run(n)
        for k, p in self.pids.items():
            self.total[k] += _cpu_s(p) - before[k]
        self.steps += n
        return per

    def line(self) -> str:
        per = {k: v / max(self.steps, 1) * 1e6 for k, v in self.total.items()}
        parts = " + ".join(f"{k} {v:.0f}" for k, v in per.items())
        return f"{parts} = {sum(per.values()):.0f} us"


def _factory() -> str | None:
    return None  # the real components, built from the case as a local run builds them


# -- the floor: bare ping-pong ------------------------------------------------------


def _settings(
    listen: list[str], connect: list[str], zenoh_shm: bool, low_latency: bool = False
) -> SessionSettings:
    """The transport's loopback peer settings; ``zenoh_shm=False`` turns zenoh's
    shared memory off (``transport/shared_memory/enabled``), ``low_latency``
    turns zenoh's low-latency transport on (``[transport] low_latency``)."""
    s = replace(peer_settings(listen, connect), low_latency=low_latency)
    if zenoh_shm:
        return s
    return replace(s, extra={"transport/shared_memory/enabled": False})


def _echo(
    listen: str, connect: str, reply_size: int, zenoh_shm: bool, poll_s: float, low_latency: bool
) -> None:
    """Child side of the ping-pong: answer every message with ``reply_size`` bytes."""
    s = open_session(_settings([listen], [connect], zenoh_shm, low_latency))
    pub = StepPublisher(s, "bench/pong")
    sub = StepSubscriber(s, "bench/ping", poll_s=poll_s)
    reply = bytearray(reply_size)
    while True:
        b = sub.recv().payload.to_bytes()
        if len(b) == 1:
            break
        pub.put(reply)
    s.close()


class PingPong:
    """A bare ping-pong with another Python process: the transport's session
    settings and publisher (:class:`~orchestrator.transport.host.StepPublisher`:
    express, blocking, shared memory for large messages as the components use
    it), ``recv()`` and ``to_bytes()`` of each message, no encoding, no physics.

    ``poll_s`` = 0: a blocking ``recv()`` on both sides (a plain zenoh
    subscriber); > 0: the components' :class:`~orchestrator.transport.host.StepSubscriber`
    with that polling time. ``low_latency``: zenoh's low-latency transport."""

    def __init__(
        self,
        out_size: int,
        back_size: int,
        *,
        zenoh_shm: bool = True,
        poll_s: float = 0.0,
        low_latency: bool = False,
    ) -> None:
        me, other = loopback_endpoint(free_tcp_port()), loopback_endpoint(free_tcp_port())
        self.s = open_session(_settings([me], [], zenoh_shm, low_latency))
        self.pub = StepPublisher(self.s, "bench/ping")
        self.sub = StepSubscriber(self.s, "bench/pong", poll_s=poll_s)
        self.proc = subprocess.Popen(
            [
                sys.executable,
                __file__,
                "--echo",
                other,
                me,
                str(back_size),
                str(int(zenoh_shm)),
                repr(poll_s),
                str(int(low_latency)),
            ],
            cwd=ROOT,
        )
        self.payload = bytearray(out_size)
        # ping until the first pong: both sides then know each other's subscriber
        deadline = time.monotonic() + 30
        while self.sub.try_recv() is None:
            if time.monotonic() > deadline:
                raise RuntimeError("no pong from the echo process")
            self.pub.put(self.payload)
            time.sleep(0.05)
        time.sleep(0.2)
        while self.sub.try_recv() is not None:
            pass
        self.block(200)

    def block(self, n: int) -> float:
        t0 = time.perf_counter()
        for _ in range(n):
            self.pub.put(self.payload)
            self.sub.recv().payload.to_bytes()
        return (time.perf_counter() - t0) / n

    def close(self) -> None:
        self.pub.put(b"x")
        self.proc.wait(10)
        self.s.close()


# -- distributed runs -----------------------------------------------------------------


def _case(steps: int, tmp: Path):
    from orchestrator.case import load_case

    return load_case(ROOT / "cases" / "rc19.toml").with_overrides(
        time={"duration": steps * 1e-5},
        output={
            "directory": str(tmp / "run"),
            "checkpoint_every": 0,
            "progress": False,
            "plots": False,
        },
        components={"structure": {"where": "spawn"}, "fluid": {"where": "spawn"}},
    )


def _message_sizes(b: int = 0) -> tuple[int, int]:
    """Bytes of the structure's and the fluid's step messages (``b`` > 0: an
    ensemble of ``b`` cases, fields (b, N))."""
    from components.fluid.piston import EnrichedPistonTheory

    rng = np.random.default_rng(0)
    lead = (b,) if b else ()
    # the structure sends the fields the fluid declares it reads: the RC-19
    # case's enriched piston theory reads dwdx and dwdt only (not w)
    reads = EnrichedPistonTheory.reads
    kin = {k: rng.standard_normal((*lead, N_NODES)) for k in reads}
    out = len(wire.encode("0" * 32, "fields", "structure", 12345, 0.12345, fields=kin))
    p = {"p": rng.standard_normal((*lead, N_NODES))}
    back = len(wire.encode("0" * 32, "fields", "fluid", 12345, 0.12345, fields=p))
    return out, back


class Distributed:
    """A started cluster with initialized (ensemble) components, stepping on demand."""

    def __init__(
        self, case, factory: str | None, ensemble: int = 0, segment: int = 0, groups: int = 1
    ) -> None:
        from orchestrator.assembly import fluid_setup, make_rom, structure_setup
        from orchestrator.transport.distributed import (
            Cluster,
            StreamingLooseScheme,
            low_latency_for,
        )
        from orchestrator.transport.ensemble import group_sizes

        # as run_distributed resolves it (an ensemble's messages are too large for it)
        low_latency = False if ensemble else low_latency_for(case, N_NODES)
        self.cluster = Cluster(case, factory=factory, low_latency=low_latency).start()
        s, f = self.cluster.handles["structure"], self.cluster.handles["fluid"]
        rom = make_rom(case)
        b = max(ensemble, 1)
        if ensemble:
            s.ensemble(ensemble)
            f.ensemble(ensemble)
            static = f.initialize({"members": [fluid_setup(case, rom.nodes)] * b})
            one = {k: v[0] for k, v in static.items()}
            kin0 = s.initialize({"members": [structure_setup(case, one, rom.n_modes)] * b})
        else:
            static = f.initialize(fluid_setup(case, rom.nodes))
            kin0 = s.initialize(structure_setup(case, static, rom.n_modes))
        self.n = case.time.n_steps
        # segment > 0: each block of ``segment`` steps is one schedule, so the
        # components stand still between blocks (they would run ahead otherwise)
        sizes = group_sizes(b, groups) if ensemble else ()
        self.scheme = StreamingLooseScheme(self.cluster, kin0, self.n, segment, groups=sizes)
        self.k = 0
        self.dt = case.time.dt

    def block(self, n: int) -> float:
        """Seconds per step over the steps of an ``n``-step schedule done after
        its first record batch arrived (the schedule's start, two control calls,
        is left out). The clock runs from the first batch's arrival to the last
        one's, so it counts only the steps after the first batch: the first
        batch holds every step done in its first ``record_interval_s`` (20 ms)."""
        self.scheme.advance(self.k, self.k * self.dt, self.dt)  # starts, waits for a batch
        self.k += 1
        t0 = time.perf_counter()
        before = 1 + self.cluster.queued_steps  # steps done by the first batch
        if n - before < n // 4:
            raise RuntimeError(
                f"only {n - before} of {n} steps after the first batch: more --steps"
            )
        for _ in range(n - 1):
            self.scheme.advance(self.k, self.k * self.dt, self.dt)
            self.k += 1
        return (time.perf_counter() - t0) / (n - before)

    def close(self) -> None:
        self.cluster.close()


def _in_process(case, steps: int) -> float:
    from orchestrator.assembly import assemble

    local = case.with_overrides(
        components={"structure": {"where": "local"}, "fluid": {"where": "local"}}
    )
    asm = assemble(local)
    dt = case.time.dt
    for k in range(200):
        asm.scheme.advance(k, k * dt, dt)
    t0 = time.perf_counter()
    for k in range(200, 200 + steps):
        asm.scheme.advance(k, k * dt, dt)
    return (time.perf_counter() - t0) / steps


def _recorder_cost(case, tmp: Path, steps: int) -> float:
    """Seconds per step of the orchestrator's recorder alone (the RC-19 rows of a
    distributed run: append per step, flushes every ``flush_every`` rows)."""
    from orchestrator.assembly import make_rom
    from orchestrator.probes import ProbeSet
    from orchestrator.recorder import Recorder

    rom = make_rom(case)
    probes = ProbeSet.from_rom(
        rom, {"displacement": case.probes.displacement, "velocity": case.probes.velocity}
    )
    rng = np.random.default_rng(0)
    q, qdot = rng.standard_normal((2, rom.n_modes)) * 1e-4
    rec = Recorder.create(
        tmp / "recorder-cost.h5",
        probes=probes,
        case_text=case.source_text,
        dt=case.time.dt,
        flush_every=case.output.flush_every,
    )
    try:
        t0 = time.perf_counter()
        for k in range(steps):
            rec.append((k + 1) * case.time.dt, q, qdot)
        rec.flush()
        return (time.perf_counter() - t0) / steps
    finally:
        rec.close(status="completed")


def _in_process_ensemble(case, b: int, steps: int) -> float:
    """Seconds per exchange of ``b`` cases stepped in one process as the
    component processes step them (members on one ROM, batched steps)."""
    from orchestrator.assembly import fluid_setup, make_component, make_rom, structure_setup
    from orchestrator.transport.ensemble import Ensemble

    rom = make_rom(case)
    structure = Ensemble([make_component(case, "structure", rom=rom) for _ in range(b)])
    fluid = Ensemble([make_component(case, "fluid") for _ in range(b)])
    static = fluid.initialize({"members": [fluid_setup(case, rom.nodes)] * b})
    one = {k: v[0] for k, v in static.items()}
    kin = structure.initialize({"members": [structure_setup(case, one, rom.n_modes)] * b})
    dt = case.time.dt

    def run(k0: int, n: int) -> None:
        nonlocal kin
        for k in range(k0, k0 + n):
            p = fluid.step(k * dt, dt, {n: kin[n] for n in ("w", "dwdx", "dwdt")})
            kin = structure.step(k * dt, dt, p)

    run(0, 100)
    t0 = time.perf_counter()
    run(100, steps)
    return (time.perf_counter() - t0) / steps


def _detection(
    case, factory: str | None, sig: signal.Signals, victim: str = "fluid"
) -> tuple[float, float]:
    """Seconds from signalling ``victim`` to the orchestrator's fault, and to the
    end of the clean-up (the other process terminated, both reaped, session closed)."""
    from components.errors import ComponentDiedError

    d = Distributed(case, factory)
    box: dict[str, float] = {}

    def loop() -> None:
        try:
            d.block(d.n - 1)
        except ComponentDiedError:
            box["raised"] = time.monotonic()

    t = threading.Thread(target=loop)
    t.start()
    closed = False
    try:
        time.sleep(1.0)
        pid = d.cluster.members[victim].spawned.pid
        hit = time.monotonic()
        os.kill(pid, sig)
        t.join(30)
        d.close()
        closed = True
        return box.get("raised", float("nan")) - hit, time.monotonic() - hit
    finally:
        if not closed:
            d.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000, help="steps per timed block")
    ap.add_argument("--repeat", type=int, default=12, help="interleaved floor/run block pairs")
    ap.add_argument(
        "--ensembles-only", action="store_true", help="only the ensemble lines (B = 1, 8, 64)"
    )
    ap.add_argument("--faults-only", action="store_true", help="only the detection lines")
    ap.add_argument("--echo", nargs=6, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.echo:
        e = args.echo
        _echo(e[0], e[1], int(e[2]), e[3] == "1", float(e[4]), e[5] == "1")
        return
    import logging

    logging.basicConfig(level=logging.ERROR)
    factory = _factory()
    tmp = Path(tempfile.mkdtemp(prefix="bench-transport-"))
    if args.ensembles_only:
        _ensembles(factory, tmp, args.repeat)
        return
    if args.faults_only:
        _faults(factory, tmp)
        return
    steps = args.steps
    case = _case(steps * (args.repeat + 3) + 1000, tmp)
    out_size, back_size = _message_sizes()
    print(f"payloads: structure -> fluid {out_size} B, fluid -> structure {back_size} B")

    # the default (low_latency = "auto", both components spawned: on), and
    # without low latency, polling or blocking
    modes = {  # name: (ping-pong floor kwargs, case of the distributed run)
        "block": ({}, case.with_overrides(transport={"poll_us": 0.0, "low_latency": False})),
        "poll": ({"poll_s": POLL_S}, case.with_overrides(transport={"low_latency": False})),
        "low latency": ({"poll_s": POLL_S, "low_latency": True}, case),
        # the step messages in same-host mailboxes, zenoh only for doorbells
        # (compared with the low-latency floor: the best zenoh offers)
        "mailbox": (
            {"poll_s": POLL_S, "low_latency": True},
            case.with_overrides(transport={"mailbox": True}),
        ),
    }
    floors = {m: PingPong(out_size, back_size, **kw) for m, (kw, _) in modes.items()}
    pp_off = PingPong(out_size, back_size, zenoh_shm=False)
    dists = {m: Distributed(c, factory, segment=steps) for m, (_, c) in modes.items()}
    me = os.getpid()
    floor_t: dict[str, list[float]] = {m: [] for m in modes}
    dist_t: dict[str, list[float]] = {m: [] for m in modes}
    floor_off: list[float] = []
    floor_cpu = {m: CpuMeter({"ping": me, "echo": floors[m].proc.pid}) for m in modes}
    dist_cpu = {
        m: CpuMeter(
            {"orchestrator": me}
            | {n: x.spawned.pid for n, x in d.cluster.members.items() if x.spawned is not None}
        )
        for m, d in dists.items()
    }
    try:
        for d in dists.values():
            d.block(steps)  # warm-up
        for _ in range(args.repeat):  # short interleaved blocks: all see the same load
            for m in modes:
                floor_t[m].append(floor_cpu[m].block(floors[m].block, steps))
                dist_t[m].append(dist_cpu[m].block(dists[m].block, steps))
            floor_off.append(pp_off.block(steps))
    finally:
        for pp in (*floors.values(), pp_off):
            pp.close()
        for m in ("block", "poll", "mailbox"):
            dists.pop(m).close()
    dist = dists["low latency"]  # the mode run_distributed takes for this case

    def ratio(num: list[float], den: list[float]) -> tuple[float, float]:
        r = sorted(x / y for x, y in zip(num, den, strict=True))
        return float(np.median(r)), r[0]

    bare = floor_t["block"]
    print(
        f"floor, bare ping-pong          {min(bare) * 1e6:8.1f} us/round trip  (best; median "
        f"{np.median(bare) * 1e6:.0f}; blocking recv(), zenoh shared memory on: the issue's floor)"
    )
    print(
        f"floor, zenoh shm off           {min(floor_off) * 1e6:8.1f} us/round trip  (best; median "
        f"{np.median(floor_off) * 1e6:.0f}; transport/shared_memory/enabled = false)"
    )
    for m, label in (("poll", "polling recv"), ("low latency", "polling + low latency")):
        f = floor_t[m]
        print(
            f"floor, {label:23s} {min(f) * 1e6:8.1f} us/round trip  (best; median "
            f"{np.median(f) * 1e6:.0f}; the components' StepSubscriber"
            + (", zenoh's low-latency transport)" if m == "low latency" else ")")
        )
    labels = {
        "block": "poll_us = 0, no low lat.",
        "poll": f"poll_us = {POLL_S * 1e6:.0f}, no low lat.",
        "low latency": "default (low latency)",
        "mailbox": "mailbox = true",
    }
    for m in modes:
        t = dist_t[m]
        med, best = ratio(t, floor_t[m])
        med_bare, best_bare = ratio(t, bare)
        print(
            f"distributed RC-19, {labels[m]:24s} {min(t) * 1e6:6.1f} us/step (best; median "
            f"{np.median(t) * 1e6:.0f}); / the same mode's floor {med:.2f} (best pair "
            f"{best:.2f}); / the bare floor {med_bare:.2f} (best pair {best_bare:.2f}); "
            "target <= 1.3"
        )
    print(
        f"cpu per round trip, bare floor {floor_cpu['block'].line()} (all threads; "
        f"{os.cpu_count()} cores)"
    )
    for m in modes:
        print(f"cpu per step, distributed, {m:12s} {dist_cpu[m].line()}")
    local = _in_process(case, 3000)
    print(f"in-process RC-19 step          {local * 1e6:8.1f} us/step")
    for m in modes:
        f = min(floor_t[m])
        print(
            f"  lower bound / {m:12s} floor {(f + local) / f:6.2f}   (best floor + in-process "
            "step) / best floor: both components' steps are on the critical path"
        )
    from orchestrator.transport.distributed import run_distributed

    n_full = 10000  # long enough to amortize the schedule start and the warm-up
    try:  # the same load for both: distributed blocks right before and after the run
        around = [dist.block(steps)]
        full = run_distributed(_case(n_full, tmp), tmp / "full-run", factory=factory)
        around.append(dist.block(steps))
    finally:
        dist.close()
    per = full.summary["wall_seconds"] / n_full
    print(
        f"run_distributed (with recorder) {per * 1e6:7.1f} us/step        "
        f"(the panel-cosim run path, {n_full} steps, loop time; distributed blocks just "
        f"before and after: {around[0] * 1e6:.0f}, {around[1] * 1e6:.0f})"
    )
    rec = _recorder_cost(case, tmp, n_full)
    print(
        f"  recorder per step            {rec * 1e6:8.1f} us (append + flushes with probes, "
        "in the orchestrator, off the data path)"
    )

    _ensembles(factory, tmp, args.repeat)

    _faults(factory, tmp)


def _faults(factory: str | None, tmp: Path) -> None:
    """The detection lines: kill and stop of the fluid, kill of the structure."""
    long = _case(400_000, tmp)
    for victim, sig in (
        ("fluid", signal.SIGKILL),
        ("fluid", signal.SIGSTOP),
        ("structure", signal.SIGKILL),
    ):
        dt, over = _detection(long, factory, sig, victim)
        print(
            f"detection {sig.name:7s} {victim:9s}   {dt:8.2f} s   (target <= 2 s); "
            f"run over, processes ended: {over:.2f} s"
        )


def _ensembles(factory: str | None, tmp: Path, repeat: int) -> None:
    """The ensemble lines: B = 1, 8, 64 cases per exchange; at 64 also pipelined."""
    for b in (1, 8, 64):
        n = max(200, min(3000, 40000 // b))
        if b == 64:
            best = _pipelined(factory, tmp, b, n, repeat)
        else:
            bcase = _case(3 * n + 400, tmp)
            ens = Distributed(bcase, factory, ensemble=b)
            try:
                ens.block(200)
                best = min(ens.block(n) for _ in range(2))
            finally:
                ens.close()
        bcase = _case(3 * n + 400, tmp)
        epp = PingPong(*_message_sizes(b), poll_s=POLL_S)
        try:
            ef = min(epp.block(n) for _ in range(2))
        finally:
            epp.close()
        ip = _in_process_ensemble(bcase, b, n)
        if b != 64:
            print(
                f"ensemble B = {b:2d}                 {best * 1e6 / b:8.1f} us/case-step  "
                f"({best * 1e6:.0f} us/exchange)"
            )
        print(
            f"  floor {ef * 1e6 / b:6.1f} + in-process batched step {ip * 1e6 / b:6.1f} = "
            f"{(ef + ip) * 1e6 / b:6.1f} us/case-step (ping-pong of the B = {b} payloads, best; "
            "the same steps in one process)"
        )


def _pipelined(factory: str | None, tmp: Path, b: int, n: int, repeat: int) -> float:
    """Prints the B = ``b`` ensemble split into G = 1, 2, 4 groups in flight
    (step messages in same-host mailboxes, the default), and G = 2 with the
    step messages as zenoh samples (``[transport] mailbox = false``), blocks
    of ``n`` steps interleaved ``repeat`` times; returns G = 1's best."""
    bcase = _case(n * (repeat + 2) + 400, tmp)
    zcase = bcase.with_overrides(transport={"mailbox": False})
    variants = {  # label: (groups, case)
        "G = 1": (1, bcase),
        "G = 2": (2, bcase),
        "G = 4": (4, bcase),
        "G = 2, zenoh samples": (2, zcase),
    }
    clusters: dict[str, Distributed] = {}
    per: dict[str, list[float]] = {k: [] for k in variants}
    try:
        for k, (g, c) in variants.items():
            # a block of n steps is one schedule: the other clusters stand still
            clusters[k] = Distributed(c, factory, ensemble=b, segment=n, groups=g)
            clusters[k].block(n)  # warm-up
        for _ in range(repeat):
            for k in variants:
                per[k].append(clusters[k].block(n))
    finally:
        for c in clusters.values():
            c.close()
    for k in variants:
        ratios = sorted(x / y for x, y in zip(per[k], per["G = 1"], strict=True))
        best, med = min(per[k]), float(np.median(per[k]))
        note = "   (target <= 15)" if k == "G = 2" else ""
        print(
            f"ensemble B = {b:2d}, {k:21s}{best * 1e6 / b:6.1f} us/case-step  "
            f"(best; median {med * 1e6 / b:.1f}; {best * 1e6:.0f} us/exchange; "
            f"/ G = 1 median {float(np.median(ratios)):.2f} over {len(ratios)} rounds){note}"
        )
    zr = sorted(x / y for x, y in zip(per["G = 2, zenoh samples"], per["G = 2"], strict=True))
    print(
        f"  G = 2: zenoh samples / mailboxes {float(np.median(zr)):.2f} "
        f"(median over the rounds; best round {zr[0]:.2f})"
    )
    return min(per["G = 1"])


if __name__ == "__main__":
    main()
