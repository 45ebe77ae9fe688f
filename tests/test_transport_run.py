"""Distributed runs end to end on short RC-19 runs: spawned and separately
started components give the in-process results bit for bit, two runs at once
(and a stray publisher) do not cross, and a killed or stopped component stops
the run within seconds, naming it and the step, with the record kept and no
process left behind."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from components.errors import ComponentDiedError
from orchestrator.recorder import read_results
from orchestrator.run import run
from orchestrator.transport import keys, wire
from orchestrator.transport.distributed import run_distributed
from orchestrator.transport.session import open_session, peer_settings
from tests.transport_procs import (
    endpoint,
    in_thread,
    kill_children,
    rc19_file_case,
    serve_children,
    signal_and_wait,
    start_serve,
    stop,
)

STEPS = 300


def _case(
    tmp_path: Path,
    rom_file: Path,
    out: str,
    *,
    steps: int = STEPS,
    placement: str = "",
    extra: str = "",
):
    output = "flush_every = 100\ncheckpoint_every = 100"
    return rc19_file_case(
        tmp_path, rom_file, out, steps=steps, output=output, extra=f"{extra}\n{placement}"
    )


SPAWN = """
[components.structure]
where = "spawn"
[components.fluid]
where = "spawn"
"""


@pytest.fixture(scope="module")
def reference(tmp_path_factory, rom_file):
    """The in-process run every distributed run must reproduce."""
    tmp = tmp_path_factory.mktemp("ref")
    return read_results(run(_case(tmp, rom_file, "local")).rundir)


def _assert_same(a, b) -> None:
    assert a.rows == b.rows == STEPS + 1
    for name in ("time", "q", "qdot", "probe_w", "probe_dwdt"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), name


@pytest.mark.timeout(90)
@pytest.mark.parametrize(
    "transport",
    [
        "",  # the default: polling, and zenoh's low-latency transport ("auto")
        "[transport]\nlow_latency = false\npoll_us = 0.0\n",  # blocking, zenoh's queues
    ],
    ids=["default", "blocking"],
)
def test_spawned_run_equals_in_process_bit_for_bit(
    tmp_path, rom_file, reference, transport
) -> None:
    from orchestrator.transport.distributed import low_latency_for

    case = _case(tmp_path, rom_file, "spawned", placement=SPAWN + transport)
    assert low_latency_for(case, 861) is (not transport)
    result = run_distributed(case)
    got = read_results(result.rundir)
    _assert_same(reference, got)
    assert got.attrs["status"] == "completed"
    assert not serve_children(), "a spawned component outlived its run"


@pytest.mark.timeout(90)
def test_components_started_separately_equal_in_process(tmp_path, rom_file, reference) -> None:
    s_ep, f_ep = endpoint(), endpoint()
    placement = f"""
[transport]
run_id = "by-hand"
[components.structure]
where = "remote"
endpoints = ["{s_ep}"]
[components.fluid]
where = "remote"
endpoints = ["{f_ep}"]
"""
    case = _case(tmp_path, rom_file, "remote", placement=placement)
    case_file = tmp_path / "remote.toml"
    case_file.write_text(case.source_text)
    # as a user would: each from the case file alone (endpoints and run id come from it)
    procs = [
        start_serve(n, case_file, "by-hand", ep, [], tmp_path / f"{n}.log")
        for n, ep in (("structure", s_ep), ("fluid", f_ep))
    ]
    try:
        result = run_distributed(case)
        _assert_same(reference, read_results(result.rundir))
        for p in procs:
            assert p.wait(15) == 0  # served one run and left cleanly
    finally:
        for p in procs:
            stop(p)


@pytest.mark.timeout(120)
def test_two_runs_at_once_and_a_stray_publisher_do_not_cross(tmp_path, rom_file, reference) -> None:
    cases = [
        _case(tmp_path, rom_file, "first", placement=SPAWN + '[transport]\nrun_id = "first"\n'),
        _case(
            tmp_path,
            rom_file,
            "second",
            placement=SPAWN + '[transport]\nrun_id = "second"\n',
            extra="[load]\ndelta_T = 20.0\n",
        ),
    ]
    results: dict[int, object] = {}
    errors: list[BaseException] = []
    stop_stray = threading.Event()

    def stray() -> None:
        # a publisher of a third run, on the same names, as fast as it can
        s = open_session(peer_settings([endpoint()], []))
        try:
            msg = wire.encode(
                "third",
                "fields",
                "structure",
                1,
                1e-5,
                fields={"q": np.ones((1, 15)), "qdot": np.ones((1, 15))},
                body={"count": 1, "final": False},
            )
            while not stop_stray.is_set():
                for name in ("structure", "fluid"):
                    s.put(keys.fields("third", name), msg)
                    s.put(keys.record("third", name), msg)
                time.sleep(0.0005)
        finally:
            s.close()

    def one(i: int) -> None:
        try:
            results[i] = run_distributed(cases[i])
        except BaseException as exc:  # noqa: BLE001 - reported below
            errors.append(exc)

    threads = [threading.Thread(target=stray)] + [
        threading.Thread(target=one, args=(i,)) for i in range(2)
    ]
    for t in threads:
        t.start()
    for t in threads[1:]:
        t.join(100)
    stop_stray.set()
    threads[0].join(10)
    assert not errors, errors
    first, second = (read_results(results[i].rundir) for i in range(2))
    _assert_same(reference, first)
    assert second.rows == STEPS + 1 and second.attrs["status"] == "completed"
    assert not np.array_equal(second.q, first.q)  # its own case, not the other's data


def _run_in_thread(case):
    return in_thread(lambda: run_distributed(case))


@pytest.mark.timeout(120)
@pytest.mark.parametrize(
    ("victim", "sig"),
    [("fluid", signal.SIGKILL), ("fluid", signal.SIGSTOP), ("structure", signal.SIGKILL)],
    ids=["kill-fluid", "stop-fluid", "kill-structure"],
)
def test_dead_or_hung_component_stops_the_run_naming_it(tmp_path, rom_file, victim, sig) -> None:
    out = f"fault-{victim}-{sig.name}"
    case = _case(tmp_path, rom_file, out, steps=200_000, placement=SPAWN)
    results = tmp_path / out / "results.h5"
    thread, box = _run_in_thread(case)
    try:
        deadline = time.monotonic() + 60
        while not results.exists() and time.monotonic() < deadline and thread.is_alive():
            time.sleep(0.02)
        time.sleep(0.5)  # well into the steps
        assert thread.is_alive(), box
        err, took = signal_and_wait(victim, sig, thread, box)
        assert isinstance(err, ComponentDiedError), box
        assert err.component == victim and err.step is not None and err.step > 0
        assert f"'{victim}'" in str(err) and f"step {err.step}" in str(err)
        assert took <= 5.0  # detection and clean-up; the benchmark times detection
        got = read_results(results.parent)
        assert got.attrs["status"] == "failed"
        assert got.rows - 1 == err.step  # every completed step recorded, nothing after
        assert not serve_children(), "a component process was left behind"
    finally:
        kill_children(thread)


@pytest.mark.timeout(120)
def test_a_survivor_that_does_not_answer_terminate_is_ended_by_signal(
    tmp_path, rom_file, caplog, monkeypatch
) -> None:
    """The structure is killed; the fluid's process lives on but never answers
    ``terminate``: the run still ends within the fault bound, the killed
    process is reaped at once, the deaf one gets SIGTERM after 0.1 s, and a
    warning names it."""
    from orchestrator.transport.launch import Spawned

    graces: dict[str, float] = {}
    stop_process = Spawned.stop

    def spied(self, grace_s: float = 2.0) -> None:  # noqa: ANN001
        graces[self.name] = grace_s
        stop_process(self, grace_s)

    monkeypatch.setattr(Spawned, "stop", spied)
    case = _case(tmp_path, rom_file, "deaf", steps=200_000, placement=SPAWN)
    results = tmp_path / "deaf" / "results.h5"
    thread, box = in_thread(
        lambda: run_distributed(case, factory="tests.transport_procs:deaf_on_terminate")
    )
    try:
        deadline = time.monotonic() + 60
        while not results.exists() and time.monotonic() < deadline and thread.is_alive():
            time.sleep(0.02)
        time.sleep(0.3)
        assert thread.is_alive(), box
        err, took = signal_and_wait("structure", signal.SIGKILL, thread, box)
        assert isinstance(err, ComponentDiedError) and err.component == "structure", box
        assert took <= 5.0  # 1.5 s for the reply, then SIGTERM
        assert graces == {"structure": 0.0, "fluid": 0.1}
        assert "'fluid' did not answer terminate" in caplog.text
        assert not serve_children(), "a component process was left behind"
        assert read_results(results.parent).attrs["status"] == "failed"
    finally:
        kill_children(thread)


@pytest.mark.timeout(60)
@pytest.mark.parametrize("broken", ["terminate", "ending"])
def test_a_failing_shutdown_step_still_closes_the_session(
    tmp_path, rom_file, monkeypatch, caplog, broken
) -> None:
    """A part of the shutdown raises (a component's terminate; the ending of
    the processes as a whole): the run still ends its processes and closes
    its zenoh session, whose callback threads would otherwise keep Python
    from exiting."""
    from orchestrator.transport.distributed import Cluster
    from orchestrator.transport.remote import RemoteComponent

    def broken_terminate(self) -> None:  # noqa: ANN001
        raise RuntimeError("broken terminate")

    end_processes = Cluster._end_processes

    def broken_ending(self) -> None:  # noqa: ANN001
        end_processes(self)
        raise RuntimeError("broken ending")

    if broken == "terminate":
        monkeypatch.setattr(RemoteComponent, "terminate", broken_terminate)
    else:
        monkeypatch.setattr(Cluster, "_end_processes", broken_ending)

    def blocking() -> set[threading.Thread]:  # the threads Python waits for at exit
        return {t for t in threading.enumerate() if not t.daemon}

    before = blocking()
    case = _case(tmp_path, rom_file, "broken", placement=SPAWN)
    if broken == "terminate":
        assert run_distributed(case).status == "completed"
        logged = [
            r.getMessage() for r in caplog.records if r.name == "orchestrator.transport.distributed"
        ]
        assert "terminate of 'structure'" in logged and "terminate of 'fluid'" in logged
    else:
        with pytest.raises(RuntimeError, match="broken ending"):
            run_distributed(case)
    assert not serve_children()
    deadline = time.monotonic() + 5  # zenoh's threads end shortly after the close
    while blocking() - before and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not blocking() - before


@pytest.mark.timeout(120)
def test_ensemble_members_equal_their_single_runs(tmp_path, rom_file, reference) -> None:
    from orchestrator.transport.ensemble import run_ensemble

    hot = "[load]\ndelta_T = 20.0\np_c = 50.0e3\n"
    single_hot = read_results(run(_case(tmp_path, rom_file, "hot-local", extra=hot)).rundir)
    cases = [
        _case(tmp_path, rom_file, "member0", placement=SPAWN),
        _case(tmp_path, rom_file, "member1", placement=SPAWN, extra=hot),
        _case(tmp_path, rom_file, "member2", placement=SPAWN),
    ]
    results = run_ensemble(cases)
    got = [read_results(r.rundir) for r in results]
    _assert_same(reference, got[0])
    _assert_same(single_hot, got[1])
    _assert_same(reference, got[2])
    assert not serve_children()


def test_ensemble_rejects_cases_that_cannot_share_processes(tmp_path, rom_file) -> None:
    from components.errors import SetupError
    from orchestrator.transport.ensemble import run_ensemble

    a = _case(tmp_path, rom_file, "a", placement=SPAWN)
    b = _case(tmp_path, rom_file, "b", placement=SPAWN, extra='[fluid]\nmodel = "classical"\n')
    with pytest.raises(SetupError, match=r"ensemble.cases\[1\].fluid"):
        run_ensemble([a, b])
    with pytest.raises(SetupError, match="used twice"):
        run_ensemble([a, a])


@pytest.mark.timeout(90)
def test_killed_orchestrator_leaves_no_component_behind(tmp_path, rom_file) -> None:
    """`panel-cosim run` SIGKILLed mid-run: its spawned components go too."""
    import subprocess
    import sys

    case = _case(
        tmp_path,
        rom_file,
        "orphans",
        steps=200_000,
        placement=SPAWN + '[transport]\nrun_id = "orphan-test"\n',
    )
    case_file = tmp_path / "orphans.toml"
    case_file.write_text(case.source_text)
    proc = subprocess.Popen(
        [sys.executable, "-m", "orchestrator.cli", "run", str(case_file), "--no-progress"],
        cwd=Path(__file__).resolve().parents[1],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )

    def serving() -> list[int]:
        pids = []
        for d in Path("/proc").iterdir():
            try:
                cmd = (d / "cmdline").read_bytes()
                state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
            except OSError:
                continue
            if b"orchestrator.serve" in cmd and b"orphan-test" in cmd and state != "Z":
                pids.append(int(d.name))
        return pids

    try:
        results = tmp_path / "orphans" / "results.h5"
        deadline = time.monotonic() + 60
        while not results.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)  # into the steps
        assert len(serving()) == 2
        proc.kill()
        proc.wait(10)
        deadline = time.monotonic() + 10
        while serving() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not serving(), "components outlived their orchestrator"
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in serving():
            os.kill(pid, signal.SIGKILL)


@pytest.mark.timeout(60)
def test_hung_but_alive_component_stops_the_run(tmp_path, rom_file) -> None:
    placement = SPAWN.replace('where = "spawn"', 'where = "spawn"\ntimeout_s = 2.0')
    case = _case(
        tmp_path,
        rom_file,
        "stuck",
        steps=200_000,
        placement=placement,
        extra='[fluid]\nmodel = "tests.transport_procs:Stuck"\noptions = { after = 150 }\n',
    )
    t0 = time.monotonic()
    with pytest.raises(
        ComponentDiedError, match=r"'fluid'.*hung: no step completed for 2\.\d s"
    ) as info:
        run_distributed(case)
    assert time.monotonic() - t0 < 40
    err = info.value
    assert err.component == "fluid" and err.step == 150  # every step the structure completed
    got = read_results(tmp_path / "stuck")
    assert got.attrs["status"] == "failed" and got.rows - 1 == err.step
    assert not serve_children()


@pytest.mark.timeout(90)
def test_distributed_checkpoint_resumes_bit_for_bit(tmp_path, rom_file, reference) -> None:
    """A spawned run stopped at step 200 (checkpoint at 200), resumed to 300."""
    from orchestrator.checkpoint import read_checkpoint
    from orchestrator.transport.distributed import resume_distributed as resume

    part = run_distributed(_case(tmp_path, rom_file, "part", steps=200, placement=SPAWN))
    assert read_checkpoint(part.rundir / "checkpoint.h5").step == 200
    resumed = resume(part.rundir, duration=STEPS * 1e-5)
    _assert_same(reference, read_results(resumed.rundir))


@pytest.mark.timeout(90)
def test_malformed_message_mid_run_stops_it_with_a_protocol_error(tmp_path, rom_file) -> None:
    """An intruder on the run's key: the fluid rejects and reports it, the run
    stops naming the fluid, the step and the mismatch; the record is kept."""
    from components.errors import ProtocolError, SimulationError

    f_ep = endpoint()
    placement = (
        '[transport]\nrun_id = "intruded"\n[components.structure]\nwhere = "spawn"\n'
        f'[components.fluid]\nwhere = "spawn"\nendpoints = ["{f_ep}"]\n'
    )
    case = _case(tmp_path, rom_file, "intruded", steps=200_000, placement=placement)
    results = tmp_path / "intruded" / "results.h5"
    thread, box = _run_in_thread(case)
    s = open_session(peer_settings([endpoint()], [f_ep]))
    try:
        deadline = time.monotonic() + 60
        while not results.exists() and time.monotonic() < deadline and thread.is_alive():
            time.sleep(0.02)
        time.sleep(0.5)
        bad = wire.encode(
            "intruder",
            "fields",
            "structure",
            10**6,
            10.0,
            fields={"w": np.zeros(861), "dwdx": np.zeros(861), "dwdt": np.zeros(861)},
        )
        pub = s.declare_publisher(keys.fields("intruded", "structure"))
        deadline = time.monotonic() + 10
        while thread.is_alive() and time.monotonic() < deadline:
            pub.put(bad)  # until the fluid's subscription has reached this session
            time.sleep(0.05)
        thread.join(30)
        err = box.get("error")
        assert isinstance(err, ProtocolError) and isinstance(err, SimulationError), box
        assert err.component == "fluid" and err.step is not None and err.step > 0
        assert "run id 'intruder' != 'intruded' (expected)" in str(err)
        got = read_results(results.parent)
        assert got.attrs["status"] == "failed" and got.rows - 1 == err.step
        assert not serve_children()
    finally:
        s.close()
        for pid in serve_children():
            os.kill(pid, signal.SIGKILL)
        thread.join(10)


@pytest.mark.timeout(90)
@pytest.mark.parametrize("batches", ["default", "held"])
def test_non_finite_state_stops_the_run_at_the_in_process_step(
    tmp_path, rom_file, monkeypatch, batches
) -> None:
    """NaN loads from step 120 on: the distributed run stops with the error, step
    and time of the in-process run (the finiteness check is per record batch).

    "held": the structure sends its records only every 50 steps, so that the
    fluid's report of step 120 (in the second schedule: checkpoints every 100
    steps) comes before steps 101-119, and the first schedule's last batch is
    an empty final one that comes after its last step (which must not be taken
    for the end of the second schedule)."""
    from components.errors import NonFiniteError
    from orchestrator.transport import distributed

    if batches == "held":
        schedule = distributed.Schedule

        def held(*args, **kw):  # noqa: ANN002, ANN003, ANN202
            return schedule(*args, **{**kw, "record_max": 50, "record_interval_s": 60.0})

        monkeypatch.setattr(distributed, "Schedule", held)
    extra = '[fluid]\nmodel = "tests.transport_procs:Blowup"\noptions = { after = 120 }\n'
    errors = []
    for where, placement in (("local", ""), ("spawn", SPAWN)):
        case = _case(
            tmp_path, rom_file, f"nan-{where}", steps=400, placement=placement, extra=extra
        )
        with pytest.raises(NonFiniteError) as info:
            (run_distributed if placement else run)(case)
        errors.append(info.value)
    local, dist = errors
    assert (dist.step, dist.time, dist.component) == (local.step, local.time, local.component)
    assert dist.step is not None and 120 <= dist.step <= 122
    left = serve_children()
    assert not left, [Path(f"/proc/{p}/cmdline").read_bytes() for p in left]
