"""Cost of encoding and putting one large step message: through the writer's
own buffer against straight into the zenoh shared-memory buffer.

    .venv/bin/python benchmarks/bench_step_message.py [--members 64] [--messages 200] [--rounds 12]

Per message of an ensemble of B members (``--members``), the time of the
sender's encode + put, three ways, in blocks of ``--messages`` messages
interleaved ``--rounds`` times in one process:

* ``old``: ``StepWriter.write`` (the fields copied into the writer's
  ``bytearray``), then ``StepPublisher.put`` (that copied whole into a fresh
  shared-memory buffer);
* ``new``: ``StepPublisher.put_step`` (``StepWriter.write_to``: the constant
  bytes between step, time and arrays, then each array, straight into the
  shared-memory buffer; zenoh 1.10's ``ZShmMut`` takes only ``bytes`` and
  ``bytearray``, so each array goes through one staging ``bytearray`` of one
  array's size, reused, instead of the whole message's);
* ``whole template``: the same, but the whole template written first and the
  arrays over it (the alternative ``write_to`` does not take: the array bytes
  written twice);
* ``one copy``: the ceiling, each array's bytes copied once into the buffer
  (what ``write_to`` does where the buffer takes an array's memory; here the
  arrays live in ``bytearray`` objects, which ``ZShmMut`` takes).

Three messages: the structure's (``w``, ``dwdx``, ``dwdt``, each (B, 861):
1.3 MB at B = 64), the structure's when the fluid reads only ``dwdx`` and
``dwdt`` (piston theory: 0.88 MB) and the fluid's (``p``, (B, 861): 0.44 MB). Another process
receives each message (``to_bytes()`` as the components read it) and answers
with one byte before the next is sent, so zenoh really sends every message and
nothing queues; only the encode + put is timed. The fields cycle through four
sets of arrays. Prints per way the median over the rounds of the per-message
mean (and the best round), and the ratio old / new: the median over the
rounds of each round's ratio (the rounds ran under about the same load).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from orchestrator.transport import wire  # noqa: E402
from orchestrator.transport.host import SHM_MIN_BYTES, StepPublisher, StepSubscriber  # noqa: E402
from orchestrator.transport.session import (  # noqa: E402
    free_tcp_port,
    loopback_endpoint,
    open_session,
    peer_settings,
)

N_NODES = 861
SETS = 4


def _receiver(listen: str, connect: str) -> None:
    """Child: read every message, answer each with one byte; a 1-byte message ends it."""
    s = open_session(peer_settings([listen], [connect]))
    ack = s.declare_publisher("bench/ack", express=True)
    sub = StepSubscriber(s, "bench/msg")
    while True:
        b = sub.recv().payload.to_bytes()
        if len(b) == 1:
            break
        ack.put(b"k")
    s.close()


def _whole_template(buf, writer: wire.StepWriter, k: int, t: float, fields) -> None:
    """The variant ``write_to`` does not take: the whole template, then the step,
    the time and the arrays over it (through one staging buffer, as ``write_to``)."""
    lay = writer.layout
    buf[:] = lay.template
    buf[lay.step_at : lay.step_at + 8] = k.to_bytes(8, "big", signed=True)
    buf[lay.t_at : lay.t_at + 8] = np.array(t, ">f8").tobytes()
    for name, o, n, shape in lay.arrays:
        stage = _STAGE.get(n) or _STAGE.setdefault(n, bytearray(8 * n))
        np.frombuffer(stage, np.float64).reshape(shape)[...] = fields[name]
        buf[o : o + 8 * n] = stage


_STAGE: dict[int, bytearray] = {}


def _one_copy(buf, writer: wire.StepWriter, k: int, t: float, held) -> None:
    """What ``write_to`` does where ``buf`` takes an array's buffer (a ZShmMut
    that did would, e.g. zenoh-python built for Python >= 3.11): each array's
    bytes copied once, here from the ``bytearray`` it lives in."""
    lay = writer.layout
    arrays = lay.arrays
    ends = [o for _, o, _, _ in arrays[1:]] + [len(lay.template)]
    head = bytearray(lay.template[: arrays[0][1]])
    head[lay.step_at : lay.step_at + 8] = k.to_bytes(8, "big", signed=True)
    head[lay.t_at : lay.t_at + 8] = np.array(t, ">f8").tobytes()
    buf[0 : len(head)] = head
    for (name, o, n, _), end in zip(arrays, ends, strict=True):
        buf[o : o + 8 * n] = held[name]
        buf[o + 8 * n : end] = lay.template[o + 8 * n : end]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--members", type=int, default=64, help="ensemble size B")
    ap.add_argument("--messages", type=int, default=200, help="messages per block")
    ap.add_argument("--rounds", type=int, default=12, help="interleaved rounds of blocks")
    ap.add_argument("--receive", nargs=2, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.receive:
        _receiver(*args.receive)
        return

    me, other = loopback_endpoint(free_tcp_port()), loopback_endpoint(free_tcp_port())
    s = open_session(peer_settings([me], []))
    pub = StepPublisher(s, "bench/msg")
    acks = StepSubscriber(s, "bench/ack")
    proc = subprocess.Popen(
        [sys.executable, __file__, "--receive", other, me], cwd=ROOT, stdin=subprocess.DEVNULL
    )
    try:
        deadline = time.monotonic() + 30
        while acks.try_recv() is None:  # until the routes are up both ways
            if time.monotonic() > deadline:
                raise RuntimeError("no answer from the receiving process")
            pub.put(bytearray(SHM_MIN_BYTES))
            time.sleep(0.05)
        time.sleep(0.2)
        while acks.try_recv() is not None:
            pass
        rng = np.random.default_rng(0)
        B = args.members
        messages = {
            "structure": ("w", "dwdx", "dwdt"),
            "structure (dwdx, dwdt only)": ("dwdx", "dwdt"),
            "fluid": ("p",),
        }
        for what, names in messages.items():
            sender = what.split()[0]
            # the arrays live in bytearrays, for the one-copy way (ordinary
            # C-contiguous float64 ndarrays for the others)
            backing = [{k: bytearray(8 * B * N_NODES) for k in names} for _ in range(SETS)]
            sets = []
            for held in backing:
                f = {k: np.frombuffer(b, np.float64).reshape(B, N_NODES) for k, b in held.items()}
                for a in f.values():
                    a[...] = rng.standard_normal((B, N_NODES))
                sets.append(f)
            held_by = {id(f): held for f, held in zip(sets, backing, strict=True)}
            writer = wire.StepWriter("bench", sender, {k: (B, N_NODES) for k in names})
            reference = wire.StepWriter("bench", sender, {k: (B, N_NODES) for k in names})

            def old(k, t, f, writer=writer):
                pub.put(writer.write(k, t, f))

            def new(k, t, f, writer=writer):
                pub.put_step(writer, k, t, f)

            def whole(k, t, f, writer=writer):
                buf = pub._alloc(writer.size)
                _whole_template(buf, writer, k, t, f)
                pub.publisher.put(buf)

            def one_copy(k, t, f, writer=writer, held_by=held_by):
                buf = pub._alloc(writer.size)
                _one_copy(buf, writer, k, t, held_by[id(f)])
                pub.publisher.put(buf)

            ways = {"old": old, "new": new, "whole template": whole, "one copy": one_copy}
            _check_same_bytes(writer, reference, sets[0], backing[0])
            per: dict[str, list[float]] = {w: [] for w in ways}
            for _ in range(args.rounds):
                for w, put in ways.items():
                    per[w].append(_block(put, acks, sets, args.messages))
            print(f"{what} message, B = {B}: {writer.size / 1e6:.2f} MB")
            for w, v in per.items():
                print(
                    f"  {w:15s} {np.median(v):7.1f} us/message (median over {args.rounds} "
                    f"rounds; best {min(v):.1f})"
                )

            def ratio(a: str, b: str, per=per) -> float:
                return float(np.median([x / y for x, y in zip(per[a], per[b], strict=True)]))

            print(
                f"  old / new       {ratio('old', 'new'):7.2f} x (median over the rounds; "
                f"whole template / new {ratio('whole template', 'new'):.2f} x; "
                f"old / one copy {ratio('old', 'one copy'):.2f} x)"
            )
    finally:
        pub.put(b"x")
        proc.wait(timeout=30)
        s.close()


def _check_same_bytes(writer: wire.StepWriter, reference: wire.StepWriter, fields, held) -> None:
    """The four ways write the same bytes (tests/test_transport_shm.py checks them on the wire)."""
    expected = reference.write(9, 9e-5, fields)
    bufs = [bytearray(b"\xa5" * writer.size) for _ in range(3)]
    assert writer.write_to(bufs[0], 9, 9e-5, fields)
    _whole_template(bufs[1], writer, 9, 9e-5, fields)
    _one_copy(bufs[2], writer, 9, 9e-5, held)
    assert all(b == expected for b in bufs), "the ways disagree"


def _block(put, acks: StepSubscriber, sets, n: int) -> float:
    """Mean encode + put time per message over ``n`` messages, in us."""
    spent = 0.0
    clock = time.perf_counter
    for k in range(n):
        f = sets[k % SETS]
        t0 = clock()
        put(k, k * 1e-5, f)
        spent += clock() - t0
        acks.recv()
    return spent / n * 1e6


if __name__ == "__main__":
    main()
