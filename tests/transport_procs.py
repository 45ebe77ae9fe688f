"""Helpers of the transport tests: free loopback ports, component processes
started by hand (as a user would), and child-process bookkeeping."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path

from orchestrator.transport.session import free_tcp_port, loopback_endpoint

ROOT = Path(__file__).resolve().parents[1]
RC19 = ROOT / "cases" / "rc19.toml"
ENSEMBLE_STEPS = 300
"""Steps of the ensemble tests' runs (and of their single-run references)."""
LOADS = (
    "",  # the RC-19 case
    "[load]\ndelta_T = 20.0\np_c = 50.0e3\n",
    "[load]\ndelta_T = 5.0\np_c = 30.0e3\n",
)
"""The ensemble tests' member loads (``[load]`` tables), one per reference single run."""


def ensemble_case(tmp: Path, rom_file: Path, out: str, *, steps: int = ENSEMBLE_STEPS, extra=""):
    """An ensemble test's member case: the RC-19 file-ROM case, flushed every 100 steps."""
    return rc19_file_case(tmp, rom_file, out, steps=steps, output="flush_every = 100", extra=extra)


def endpoint() -> str:
    """A loopback TCP endpoint on a port that was free a moment ago."""
    return loopback_endpoint(free_tcp_port())


def start_serve(
    name: str, case: Path, run_id: str, listen: str, connect: Sequence[str], log: Path, *extra: str
) -> subprocess.Popen:
    """``python -m components.<name> CASE --run-id ...`` as a user would start it."""
    cmd = [
        sys.executable,
        "-m",
        f"components.{name}",
        str(case),
        "--run-id",
        run_id,
        "--listen",
        listen,
        "--wait",
        "60",
        *extra,
    ]
    if connect:
        cmd += ["--connect", *connect]
    out = open(log, "ab")  # noqa: SIM115
    try:
        return subprocess.Popen(
            cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )
    finally:
        out.close()


def stop(proc: subprocess.Popen) -> None:
    """End a process for sure (also a SIGSTOPped one)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGCONT)
        proc.kill()
    proc.wait(10)


def serve_children(name: str | None = None) -> list[int]:
    """Pids of this process's children running ``orchestrator.serve`` (Linux /proc)."""
    me = os.getpid()
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmdline = (d / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        state = stat.rsplit(")", 1)[1].split()[0]
        if ppid != me or state == "Z" or b"orchestrator.serve" not in cmdline:
            continue
        if name is None or name.encode() in cmdline:
            pids.append(int(d.name))
    return pids


class Stuck:
    """A fluid model (``tests.transport_procs:Stuck``) whose process stays alive
    but stops answering after ``after`` pressure calls: a hung step."""

    def __new__(cls, flow, after: int = 50, **kw):  # noqa: ANN001, ANN204
        import time

        from components.fluid.piston import ClassicalPistonTheory

        class _Stuck(ClassicalPistonTheory):
            name = "stuck"

            def pressure(self, w, dwdx, dwdt, out=None):  # noqa: ANN001, ANN201
                self.calls = getattr(self, "calls", 0) + 1
                if self.calls > after:
                    time.sleep(3600)
                return super().pressure(w, dwdx, dwdt, out=out)

        return _Stuck(flow, **kw)


class Blowup:
    """A fluid model (``tests.transport_procs:Blowup``) whose pressure turns
    into NaN after ``after`` calls: a run that must stop with a NonFiniteError."""

    def __new__(cls, flow, after: int = 50, **kw):  # noqa: ANN001, ANN204
        import numpy as np

        from components.fluid.piston import ClassicalPistonTheory

        class _Blowup(ClassicalPistonTheory):
            name = "blowup"

            def pressure(self, w, dwdx, dwdt, out=None):  # noqa: ANN001, ANN201
                self.calls = getattr(self, "calls", 0) + 1
                p = super().pressure(w, dwdx, dwdt, out=out)
                if self.calls > after:
                    p = np.full_like(p, np.nan)
                return p

        return _Blowup(flow, **kw)


def deaf_on_terminate(case, name: str):  # noqa: ANN001, ANN201
    """A component factory (``--factory tests.transport_procs:deaf_on_terminate``):
    the case's component, whose ``terminate`` never returns, so that its process
    stays alive and answers no ``terminate`` call (a host stuck in its shutdown)."""
    from orchestrator.assembly import make_component

    comp = make_component(case, name)
    comp.terminate = lambda: time.sleep(3600)
    return comp


def rc19_file_case(
    tmp_path: Path, rom_file: Path, out: str, *, steps: int, output: str = "", extra: str = ""
):
    """The RC-19 case on the ROM file ``rom_file`` (conftest), ``steps`` steps of
    10 us, writing to ``tmp_path / out``; ``output``: more ``[output]`` keys,
    ``extra``: more sections (placement, fluid model, load)."""
    from orchestrator.case import parse_case

    text = f"""
[case]
name = "{out}"
[rom]
source = "file"
path = "{rom_file}"
calibration_f1 = 260.0
[time]
duration = {steps * 1e-5}
[output]
directory = "{tmp_path / out}"
progress = false
plots = false
{output}
{extra}
"""
    return parse_case(text, tmp_path)


def in_thread(fn: Callable[[], object]) -> tuple[threading.Thread, dict[str, object]]:
    """Run ``fn()`` (a run) in a thread: its value lands in ``box["result"]``; what
    it raises in ``box["error"]``, with ``box["at"]`` (monotonic s) and ``box["tb"]``."""
    box: dict[str, object] = {}

    def target() -> None:
        try:
            box["result"] = fn()
        except BaseException as exc:  # noqa: BLE001 - inspected by the test
            box["error"] = exc
            box["at"] = time.monotonic()
            box["tb"] = traceback.format_exc()

    thread = threading.Thread(target=target)
    thread.start()
    return thread, box


def signal_and_wait(
    name: str, sig: signal.Signals, thread: threading.Thread, box: dict[str, object]
) -> tuple[object, float]:
    """Send ``sig`` to this process's spawned ``name`` while the run of
    :func:`in_thread` goes on, and wait (30 s at most) for the run to end.
    Returns what the run raised and the seconds from the signal to it."""
    (pid,) = serve_children(name)
    os.kill(pid, sig)
    hit = time.monotonic()
    thread.join(30)
    assert not thread.is_alive(), f"the run went on after {sig.name} of the {name}"
    return box.get("error"), float(box.get("at", float("inf"))) - hit


def kill_children(thread: threading.Thread) -> None:
    """SIGKILL every spawned component this process has left, then join ``thread``."""
    for pid in serve_children():
        os.kill(pid, signal.SIGKILL)
    thread.join(10)
