"""The ``rom`` commands of ``panel-cosim``.

    panel-cosim rom build -o FILE [--modes 15] [--calibrate-f1 260 | --no-calibrate] [--json]
    panel-cosim rom info FILE [--json]
    panel-cosim rom riks [FILE | rc19] [--delta-T 11.7] [--dp-max PA] [--json] [--out PATH.h5|.csv]

``rom build`` builds the RC-19 ROM (thermal modes: uniform 1 K and the
zero-mean adiabatic wall temperature of the fluid's default boundary-layer
table), calibrates it (section 5.4) unless told not to, writes it to FILE and
prints its summary: frequencies with mode labels, the critical buckling mean
temperature differential before and after calibration, and what the
calibration changed. ``--json`` prints the same summary as JSON.

``rom riks`` follows the static equilibrium path under a varying uniform
pressure differential at a fixed mean temperature differential by arc length
(:mod:`components.structure.continuation`, the paper's Fig. 18 analysis) and
prints its special points: limit and bifurcation points and the equilibria at
zero pressure, with the displacement at the probe x/Lp = 0.75, y/Lp = 0.25.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

__all__ = ["register", "rom_summary", "write_path"]


def rom_summary(rom: Any) -> dict[str, Any]:
    """Frequencies (Hz) with labels, critical dT (K), damping and provenance
    highlights of a ROM, as a JSON-ready dict."""
    from components.errors import SetupError
    from components.structure.builder import frequencies_hz
    from components.structure.statics import critical_delta_T

    f = frequencies_hz(rom)
    labels = rom.mode_labels or tuple("?" for _ in f)
    try:
        dT_cr: float | None = critical_delta_T(rom)
    except SetupError:
        dT_cr = None
    prov = rom.provenance
    return {
        "n_modes": rom.n_modes,
        "n_nodes": rom.n_nodes,
        "n_thermal": rom.n_thermal,
        "modes": [{"label": lab, "f_hz": float(v)} for lab, v in zip(labels, f, strict=True)],
        "mode_label_convention": prov.get("mode_label_convention"),
        "critical_delta_T_K": dT_cr,
        "alpha_d_per_s": rom.alpha_d,
        "beta_d_s": rom.beta_d,
        "panel_m": {"length": rom.length, "width": rom.width, "thickness": rom.thickness},
        "calibration": prov.get("calibration"),
        "code_version": prov.get("code_version"),
        "builder": prov.get("builder"),
    }


def _build(args: argparse.Namespace) -> int:
    from pathlib import Path

    from components.errors import SetupError
    from components.structure.builder import build_rc19_rom, calibrate
    from components.structure.romfile import save_rom

    folder = Path(args.output).parent
    if not folder.is_dir():  # fail before the build, not after it
        raise SetupError("rom_file", f"folder {folder} does not exist")
    t0 = time.perf_counter()
    rom, _ = build_rc19_rom(n_modes=args.modes)
    build_s = time.perf_counter() - t0
    before = rom_summary(rom)
    record = None
    if args.calibrate_f1 is not None:
        rom, record = calibrate(rom, args.calibrate_f1)
    path = save_rom(rom, args.output)
    after = rom_summary(rom)
    summary = {
        "file": str(path),
        "build_time_s": build_s,
        "n_modes": rom.n_modes,
        "mode_label_convention": before["mode_label_convention"],
        "modes": [
            {
                "label": b["label"],
                "f_hz": b["f_hz"],
                "f_calibrated_hz": a["f_hz"] if record else None,
            }
            for b, a in zip(before["modes"], after["modes"], strict=True)
        ],
        "critical_delta_T_K": {
            "uncalibrated": before["critical_delta_T_K"],
            "calibrated": after["critical_delta_T_K"] if record else None,
        },
        "calibration": record,
        "alpha_d_per_s": rom.alpha_d,
        "beta_d_s": rom.beta_d,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    print(f"RC-19 ROM: {rom.n_modes} modes, built in {build_s:.2f} s, written to {path}")
    print(f"mode labels {summary['mode_label_convention']}")
    head = "  mode  label     f (Hz)" + ("   calibrated (Hz)" if record else "")
    print(head)
    for k, m in enumerate(summary["modes"], start=1):
        line = f"  {k:4d}  {m['label']:<7s} {m['f_hz']:9.2f}"
        if record:
            line += f"   {m['f_calibrated_hz']:15.2f}"
        print(line)
    crit = summary["critical_delta_T_K"]
    text = f"critical buckling mean dT: {crit['uncalibrated']:.3f} K (uncalibrated)"
    if record:
        text += f", {crit['calibrated']:.3f} K (calibrated)"
    print(text)
    if record:
        print(
            f"calibration: K1[0,0] {record['K1_00_old']:.6e} -> {record['K1_00_new']:.6e} 1/s^2, "
            f"f1 {record['f1_old_hz']:.2f} -> {record['f1_new_hz']:.2f} Hz"
        )
    else:
        print("calibration: none (--no-calibrate)")
    print(f"Rayleigh damping: alpha_d = {rom.alpha_d:g} 1/s, beta_d = {rom.beta_d:g} s")
    return 0


def _info(args: argparse.Namespace) -> int:
    from components.structure.romfile import load_rom

    rom = load_rom(args.file)
    summary = {"file": str(args.file), **rom_summary(rom)}
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    p = summary["panel_m"]
    print(
        f"{args.file}: {rom.n_modes} modes, {rom.n_nodes} nodes, {rom.n_thermal} thermal modes; "
        f"panel {p['length']:g} x {p['width']:g} x {p['thickness']:g} m"
    )
    if summary["mode_label_convention"]:
        print(f"mode labels {summary['mode_label_convention']}")
    for k, m in enumerate(summary["modes"], start=1):
        print(f"  {k:4d}  {m['label']:<7s} {m['f_hz']:9.2f} Hz")
    crit = summary["critical_delta_T_K"]
    print(
        "critical buckling mean dT: "
        + (f"{crit:.3f} K" if crit is not None else "n/a (K1 - Kth.tau(0) not positive definite)")
    )
    cal = summary["calibration"]
    if cal:
        print(
            f"calibrated: K1[0,0] {cal['K1_00_old']:.6e} -> {cal['K1_00_new']:.6e} 1/s^2, "
            f"f1 {cal['f1_old_hz']:.2f} -> {cal['f1_new_hz']:.2f} Hz"
        )
    else:
        print("calibrated: no")
    print(f"Rayleigh damping: alpha_d = {rom.alpha_d:g} 1/s, beta_d = {rom.beta_d:g} s")
    print(f"built by: {summary['builder'] or 'unknown'} (version {summary['code_version']})")
    return 0


def write_path(path: Any, out: str) -> str:
    """Write an :class:`~components.structure.continuation.EquilibriumPath` to
    ``out`` (``.h5``: every array and the special points; ``.csv``: one row per
    path point), through a temporary file renamed into place. Returns the path."""
    import os
    import tempfile
    from pathlib import Path

    import numpy as np

    from components.errors import SetupError

    target = Path(out)
    suffix = target.suffix.lower()
    if suffix not in (".h5", ".hdf5", ".csv"):
        raise SetupError("out", f"must end in .h5, .hdf5 or .csv, got {out!r}")
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp")
    os.close(fd)
    try:
        if suffix == ".csv":
            k = path.eigenvalues.shape[1]
            cols = [path.lam, path.s, path.probe, path.stable.astype(float), *path.eigenvalues.T]
            head = "lam,s,w_probe_m,stable," + ",".join(f"eigenvalue_{j}_per_s2" for j in range(k))
            np.savetxt(tmp, np.column_stack(cols), delimiter=",", header=head, comments="")
        else:
            import h5py

            with h5py.File(tmp, "w") as f:
                for name in ("lam", "q", "s", "eigenvalues", "stable", "probe"):
                    f[name] = getattr(path, name)
                f.attrs["stop_reason"] = path.stop_reason
                for key, value in path.info.items():
                    f.attrs[key] = value
                g = f.create_group("special")
                g["kind"] = np.array([p.kind for p in path.special], dtype="S16")
                g["step"] = np.array([p.step for p in path.special], dtype=np.int64)
                g["lam"] = np.array([p.lam for p in path.special])
                g["probe"] = np.array([p.probe for p in path.special])
                g["q"] = np.array([p.q for p in path.special]).reshape(-1, path.q.shape[1])
                g["stable"] = np.array([p.stable for p in path.special], dtype=bool)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return str(target)


def _riks(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np

    from components.errors import SetupError
    from components.structure.continuation import rom_equilibrium_path

    for name in ("delta_T", "dp_max"):
        if not np.isfinite(getattr(args, name)):
            raise SetupError(name.replace("_", "-"), f"must be finite, got {getattr(args, name)}")
    if args.dp_max <= 0:
        raise SetupError("dp-max", f"must be > 0, got {args.dp_max}")
    if args.out is not None:  # fail before the path, not after it
        if Path(args.out).suffix.lower() not in (".h5", ".hdf5", ".csv"):
            raise SetupError("out", f"must end in .h5, .hdf5 or .csv, got {args.out!r}")
        if not Path(args.out).parent.is_dir():
            raise SetupError("out", f"folder {Path(args.out).parent} does not exist")
    if args.rom == "rc19":
        from components.structure.builder import build_rc19_rom

        rom, _ = build_rc19_rom(n_modes=15, f1_hz=260.0)
    else:
        from components.structure.romfile import load_rom

        rom = load_rom(args.rom)
    t0 = time.perf_counter()
    path = rom_equilibrium_path(
        rom,
        args.delta_T,
        lam_min=-args.dp_max,
        lam_max=args.dp_max,
        lam_start=-args.dp_max,
        max_steps=args.max_steps,
    )
    elapsed = time.perf_counter() - t0
    h = rom.thickness
    points = [
        {
            "kind": p.kind,
            "step": p.step,
            "dp_Pa": p.lam,
            "w_probe_m": p.probe,
            "w_over_h": p.probe / h,
            "lowest_eigenvalue_per_s2": float(p.eigenvalues[0]),
            "stable": p.stable,
        }
        for p in path.special
    ]
    summary = {
        "rom": args.rom,
        "delta_T_K": args.delta_T,
        "dp_range_Pa": [-args.dp_max, args.dp_max],
        "probe_fractions": list(path.info["probe_fractions"]),
        "n_points": int(path.lam.size),
        "stop_reason": path.stop_reason,
        "time_s": elapsed,
        "special_points": points,
        "file": write_path(path, args.out) if args.out else None,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    x, y = path.info["probe_fractions"]
    print(
        f"equilibrium path of {args.rom}: delta_T = {args.delta_T:g} K, dp = p_l - p_c from "
        f"{-args.dp_max:g} Pa, {path.lam.size} points in {elapsed:.2f} s, stop: {path.stop_reason}"
    )
    print(f"probe x/Lp = {x:g}, y/Lp = {y:g}; dp > 0 pushes into the cavity, w > 0 out of it")
    print("  step  kind          dp (Pa)     w/h   lowest eigenvalue (1/s^2)  stable")
    for p in points:
        print(
            f"  {p['step']:4d}  {p['kind']:<11s} {p['dp_Pa']:10.2f}  {p['w_over_h']:7.3f}"
            f"  {p['lowest_eigenvalue_per_s2']:24.4e}  {'yes' if p['stable'] else 'no'}"
        )
    if summary["file"]:
        print(f"wrote {summary['file']}")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``rom`` command group to the ``panel-cosim`` parser."""
    rom = subparsers.add_parser("rom", help="build or inspect a structural ROM file")
    sub = rom.add_subparsers(dest="rom_command", required=True, metavar="SUBCOMMAND")

    build = sub.add_parser(
        "build",
        help="build the RC-19 ROM into an HDF5 file and print its summary",
        description="Build the RC-19 structural ROM (von Karman Ritz model, exact in-plane "
        "condensation) into an HDF5 ROM file and print its summary.",
    )
    build.add_argument("-o", "--output", required=True, help="ROM file to write (HDF5)")
    build.add_argument("--modes", type=int, default=15, help="number of modes (default 15)")
    cal = build.add_mutually_exclusive_group()
    cal.add_argument(
        "--calibrate-f1",
        type=float,
        default=260.0,
        metavar="HZ",
        help="section 5.4 calibration K1[0,0] <- (2 pi f1)^2 (default 260 Hz)",
    )
    cal.add_argument(
        "--no-calibrate",
        dest="calibrate_f1",
        action="store_const",
        const=None,
        help="write the uncalibrated ROM",
    )
    build.add_argument("--json", action="store_true", help="print the summary as JSON")
    build.set_defaults(func=_build)

    info = sub.add_parser("info", help="print the summary of a ROM file")
    info.add_argument("file", help="ROM file (HDF5)")
    info.add_argument("--json", action="store_true", help="print the summary as JSON")
    info.set_defaults(func=_info)

    riks = sub.add_parser(
        "riks",
        help="follow the static equilibrium path under a varying pressure (arc length)",
        description="Follow the static equilibrium path of a ROM under a uniform pressure "
        "differential dp = p_l - p_c varying from -DP_MAX to DP_MAX at a fixed mean temperature "
        "differential, by arc length (modified Riks), and print its limit points, bifurcation "
        "points and zero-pressure equilibria with the displacement at x/Lp = 0.75, y/Lp = 0.25.",
    )
    riks.add_argument(
        "rom", nargs="?", default="rc19", help="ROM file (HDF5), or rc19 (default: build it)"
    )
    riks.add_argument(
        "--delta-T", dest="delta_T", type=float, default=11.7, help="mean dT in K (default 11.7)"
    )
    riks.add_argument(
        "--dp-max",
        dest="dp_max",
        type=float,
        default=3000.0,
        metavar="PA",
        help="pressure range +-PA; the path starts at -PA (default 3000)",
    )
    riks.add_argument(
        "--max-steps", dest="max_steps", type=int, default=5000, help="path steps (default 5000)"
    )
    riks.add_argument("--json", action="store_true", help="print the result as JSON")
    riks.add_argument("--out", help="also write the path to PATH.h5 or PATH.csv")
    riks.set_defaults(func=_riks)
