"""Shared pytest fixtures (structure engineer owns this file; others may append).

``rc19_rom`` and ``rc19_rom_calibrated`` are built once per test session
(about a second each): the 15-mode RC-19 ROM, uncalibrated and with the
section 5.4 calibration ``f1 = 260 Hz``; ``rom_file`` is the calibrated one as
a ROM file. Treat them as read-only.
"""

from __future__ import annotations

import os

# Single-threaded BLAS unless the caller says otherwise: on a small shared
# machine OpenBLAS threads oversubscribe the cores and the dense Ritz-model
# products run 10x slower (measured: 6.1 s -> 0.4 s for one full-basis solve).
# Set before numpy is first imported, which happens below.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402

from components.structure.builder import build_rc19_rom, calibrate  # noqa: E402


@pytest.fixture(scope="session")
def rc19_rom():
    """The uncalibrated 15-mode RC-19 ROM (f1 about 237.4 Hz)."""
    rom, _ = build_rc19_rom(n_modes=15)
    return rom


@pytest.fixture(scope="session")
def rc19_rom_calibrated(rc19_rom):
    """The RC-19 ROM calibrated to f1 = 260 Hz (K1[0, 0] = (2 pi 260)^2)."""
    rom, _ = calibrate(rc19_rom, 260.0)
    return rom


@pytest.fixture(scope="session")
def rom_file(tmp_path_factory, rc19_rom_calibrated):
    """``rc19_rom_calibrated`` saved as a ROM file (cases use ``rom.source = "file"``)."""
    from components.structure.romfile import save_rom

    path = tmp_path_factory.mktemp("rom") / "rc19_f260.h5"
    save_rom(rc19_rom_calibrated, path)
    return path


@pytest.fixture(scope="session")
def load_singles(tmp_path_factory, rom_file):
    """The in-process single run of each of ``transport_procs.LOADS``
    (``ENSEMBLE_STEPS`` steps): what each ensemble member must equal bit for bit."""
    from orchestrator.recorder import read_results
    from orchestrator.run import run
    from tests.transport_procs import ENSEMBLE_STEPS, LOADS, rc19_file_case

    tmp = tmp_path_factory.mktemp("singles")
    return [
        read_results(
            run(rc19_file_case(tmp, rom_file, f"s{i}", steps=ENSEMBLE_STEPS, extra=load)).rundir
        )
        for i, load in enumerate(LOADS)
    ]
