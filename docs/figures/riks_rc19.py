"""Fig. 18 analog: the static equilibrium path of the thermally buckled RC-19
panel under a varying pressure differential, by arc length (modified Riks).

Calibrated 15-mode RC-19 ROM, mean dT = 11.7 K (fixed thermal load), uniform
dp = p_l - p_c from -2.5 kPa (pushing out of the cavity; the start, marked x)
to +2.5 kPa. Left: dp against w/h at the probe x/Lp = 0.75, y/Lp = 0.25;
right: the lowest eigenvalue of the tangent stiffness against the same w/h.
Writes ``docs/figures/riks_rc19.png`` and prints the special points.

    .venv/bin/python docs/figures/riks_rc19.py
"""

from __future__ import annotations

import os
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # 10x faster on a busy 2-core box

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from components.structure.builder import build_rc19_rom  # noqa: E402
from components.structure.continuation import rom_equilibrium_path  # noqa: E402

DELTA_T = 11.7  # K, paper Fig. 18
DP_MAX = 2500.0  # Pa, beyond every limit load


def _segments(x: np.ndarray, y: np.ndarray, mask: np.ndarray) -> list[tuple[np.ndarray, ...]]:
    """Runs of consecutive points where ``mask`` holds (one shared end point
    between runs, so the curve stays connected)."""
    runs, start = [], 0
    for i in range(1, mask.size + 1):
        if i == mask.size or mask[i] != mask[start]:
            end = min(i + 1, mask.size)
            runs.append((x[start:end], y[start:end], bool(mask[start])))
            start = i
    return runs


def main() -> None:
    rom, _ = build_rc19_rom(n_modes=15, f1_hz=260.0)
    h = rom.thickness
    t0 = time.perf_counter()
    path = rom_equilibrium_path(rom, DELTA_T, lam_min=-DP_MAX, lam_max=DP_MAX)
    elapsed = time.perf_counter() - t0
    w = path.probe / h
    dp = path.lam / 1e3
    ev = path.eigenvalues[:, 0] / 1e6
    print(
        f"dT = {DELTA_T} K: {path.lam.size} path points in {elapsed:.2f} s, "
        f"stop: {path.stop_reason}"
    )
    print("  kind          dp (Pa)     w/h   lowest eigenvalue (1/s^2)  stable")
    for p in path.special:
        print(
            f"  {p.kind:<11s} {p.lam:10.2f}  {p.probe / h:7.3f}  {p.eigenvalues[0]:24.4e}  "
            f"{'yes' if p.stable else 'no'}"
        )

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11.0, 4.9))
    for ax, y in ((ax1, dp), (ax2, ev)):
        for xs, ys, stable in _segments(w, y, path.stable):
            ax.plot(xs, ys, "-" if stable else "--", color="C0" if stable else "0.55", lw=1.3)
        ax.axhline(0.0, color="0.8", lw=0.8, zorder=0)
        ax.axvline(0.0, color="0.8", lw=0.8, zorder=0)
        ax.plot(w[0], y[0], "kx", ms=9, mew=2, zorder=5)
    style = {
        "limit": dict(marker="^", color="C3", label="limit point"),
        "bifurcation": dict(marker="D", color="C2", label="bifurcation point"),
    }
    for kind, st in style.items():
        pts = path.points(kind)
        if pts:
            x = [p.probe / h for p in pts]
            ax1.plot(x, [p.lam / 1e3 for p in pts], ls="none", ms=6, zorder=4, **st)
            st = {**st, "label": None}
            ax2.plot(x, [p.eigenvalues[0] / 1e6 for p in pts], ls="none", ms=5, zorder=4, **st)
    zero = path.points("load")
    for stable, face, label in ((True, "k", "stable, dp = 0"), (False, "none", "unstable, dp = 0")):
        pts = [p for p in zero if p.stable == stable]
        if pts:
            ax1.plot(
                [p.probe / h for p in pts],
                [0.0] * len(pts),
                "o",
                mfc=face,
                mec="k",
                ms=6,
                zorder=4,
                label=label,
            )
    ax1.plot([], [], "-", color="C0", label="stable branch")
    ax1.plot([], [], "--", color="0.55", label="unstable branch")
    ax1.plot([], [], "kx", mew=2, label="start")
    ax1.set_xlabel("w / h at x/Lp = 0.75, y/Lp = 0.25 (positive out of the cavity)")
    ax1.set_ylabel("dp = p_l - p_c (kPa, positive into the cavity)")
    fig.legend(loc="lower center", ncol=7, fontsize=8, frameon=False)
    ax2.set_xlabel("w / h at x/Lp = 0.75, y/Lp = 0.25")
    ax2.set_ylabel("lowest eigenvalue of the tangent stiffness (10^6 1/s^2)")
    fig.suptitle(
        f"RC-19, 15-mode calibrated ROM, mean dT = {DELTA_T} K: arc-length (Riks) path under "
        "a uniform pressure differential",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    out = Path(__file__).with_suffix(".png")
    fig.savefig(out, dpi=150)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
