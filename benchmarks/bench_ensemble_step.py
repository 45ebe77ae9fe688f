"""Microseconds per member-step of the ensemble's batched structure step
(``StructureComponent.step_batch``, B members in lock-step) against the
members stepped one by one (``StructureComponent.step``), in one run.

    python benchmarks/bench_ensemble_step.py [--sizes 1 8 64] [--steps 200] [--repeats 5]
                                             [--integrator newmark|energy] [--json]

Workload: the RC-19 ROM (calibrated f1 = 260 Hz), members spread over
delta_T = 0..20 K and p_c = 50..52 kPa, each started at a mode-1 deflection
of 0.7 thickness, under a travelling nodal pressure wave (so every step is
dynamic and takes Newton iterations; 16 frames of the wave cycled, so that a
step's pressures come from the shared cache as when the fluid has just
written them, not from main memory). Both paths step the same
members' states from the same start; the batched results are checked bit
for bit against the single steps before timing. Prints per B: the best and
median us per member-step of both paths and the ratio single / batched.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from components.structure.builder import build_rc19_rom, calibrate
from components.structure.component import StructureComponent
from components.structure.rom import Rom


def make_members(rom: Rom, B: int, integrator: str) -> list[StructureComponent]:
    q0 = np.zeros(rom.n_modes)
    q0[0] = 0.7 * rom.thickness / np.abs(rom.phi[:, 0]).max()
    members = []
    for b in range(B):
        c = StructureComponent(rom, integrator=integrator)
        s = b / max(B - 1, 1)
        c.initialize({"delta_T": 20.0 * s, "p_c": 50e3 + 2e3 * s, "q0": q0})
        members.append(c)
    return members


FRAMES = 16


def pressures(rom: Rom, B: int, n_frames: int = FRAMES) -> np.ndarray:
    """(n_frames, B, N) nodal pressures, Pa: a travelling wave about 48.7 kPa."""
    x = rom.nodes[:, 0] / rom.length
    k = np.arange(n_frames)[:, None, None]
    shift = 100.0 * np.arange(B)[None, :, None]
    return 48.7e3 + shift + 900.0 * np.sin(2 * np.pi * (2 * x[None, None, :] - 2.5e-3 * k))


def timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def bench(rom: Rom, B: int, n_steps: int, repeats: int, integrator: str) -> dict[str, float]:
    dt = 1e-5
    P = pressures(rom, B)
    batch = make_members(rom, B, integrator)
    alone = make_members(rom, B, integrator)
    start = [m.get_state() for m in batch]
    # bit-for-bit check on the workload itself (a few steps), then restart
    for k in range(5):
        out = StructureComponent.step_batch(batch, k * dt, dt, {"p": P[k % FRAMES]})
        for b, m in enumerate(alone):
            o = m.step(k * dt, dt, {"p": P[k % FRAMES, b]})
            if not all(np.array_equal(out[f][b], o[f]) for f in o):
                raise SystemExit(f"B={B}: batched step differs from member {b}'s step at {k}")

    def restart() -> None:
        for group in (batch, alone):
            for m, s in zip(group, start, strict=True):
                m.set_state(s)

    rows = [[P[f, b] for b in range(B)] for f in range(FRAMES)]

    def run_batch() -> None:
        for k in range(n_steps):
            StructureComponent.step_batch(batch, k * dt, dt, {"p": P[k % FRAMES]})

    def run_single() -> None:
        for k in range(n_steps):
            row = rows[k % FRAMES]
            for b, m in enumerate(alone):
                m.step(k * dt, dt, {"p": row[b]})

    restart()
    run_batch()  # warm-up: first-call costs (caches, page faults) stay out
    run_single()
    tb, ts = [], []
    for _ in range(repeats):  # interleaved: both paths see the same machine load
        restart()
        tb.append(timed(run_batch) / (n_steps * B) * 1e6)
        ts.append(timed(run_single) / (n_steps * B) * 1e6)
    return {
        "B": B,
        "batch_best_us": min(tb),
        "batch_median_us": float(np.median(tb)),
        "single_best_us": min(ts),
        "single_median_us": float(np.median(ts)),
        "ratio_best": min(ts) / min(tb),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 8, 64])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--integrator", choices=("newmark", "energy"), default="newmark")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rom, _ = build_rc19_rom(n_modes=15)
    rom, _ = calibrate(rom, 260.0)
    rows = [bench(rom, B, args.steps, args.repeats, args.integrator) for B in args.sizes]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(
        f"structure step per member-step, us ({args.integrator}; best / median of "
        f"{args.repeats} x {args.steps} steps)"
    )
    print(f"{'B':>4} {'step_batch':>17} {'member.step':>17} {'single/batch':>13}")
    for r in rows:
        print(
            f"{r['B']:>4} {r['batch_best_us']:8.2f} /{r['batch_median_us']:7.2f} "
            f"{r['single_best_us']:8.2f} /{r['single_median_us']:7.2f} {r['ratio_best']:13.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
