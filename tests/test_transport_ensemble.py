"""Pipelined ensembles: the cases split into groups in flight at once.

Each member of a pipelined ensemble (2 groups, 3 uneven groups) is bit for bit
its single in-process run, so results do not depend on the grouping; a killed
component stops a grouped run naming it and the step, with every step that all
groups completed recorded for every member; the group splits and the grouped
schedule are checked."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import numpy as np
import pytest

from components.errors import ComponentDiedError, ProtocolError, SetupError
from orchestrator.recorder import read_results
from orchestrator.transport.ensemble import group_sizes, run_ensemble
from orchestrator.transport.host import LEADER, Schedule
from tests.transport_procs import ENSEMBLE_STEPS as STEPS
from tests.transport_procs import (
    LOADS,
    ensemble_case,
    in_thread,
    kill_children,
    serve_children,
    signal_and_wait,
)

SPAWN = """
[components.structure]
where = "spawn"
[components.fluid]
where = "spawn"
"""


def _case(tmp_path: Path, rom_file: Path, out: str, *, steps=STEPS, extra="", placement=""):
    return ensemble_case(tmp_path, rom_file, out, steps=steps, extra=f"{extra}\n{placement}")


def _assert_same(a, b) -> None:
    assert a.rows == b.rows == STEPS + 1
    for name in ("time", "q", "qdot", "probe_w", "probe_dwdt"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.tobytes() == y.tobytes(), name


def test_group_sizes_split_evenly_first_groups_larger() -> None:
    assert group_sizes(64, 1) == ()
    assert group_sizes(64, 2) == (32, 32)
    assert group_sizes(5, 3) == (2, 2, 1)
    assert sum(group_sizes(63, 4)) == 63
    with pytest.raises(SetupError, match="ensemble.groups"):
        group_sizes(3, 4)
    with pytest.raises(SetupError, match="ensemble.groups"):
        group_sizes(3, 0)


def test_schedule_groups_go_on_the_wire_and_bad_ones_are_rejected() -> None:
    s = Schedule(0, 10, 1e-5, LEADER, {"p": (5, 861)}, groups=(2, 2, 1))
    assert Schedule.from_wire(s.to_wire()) == s
    assert Schedule.from_wire({**s.to_wire(), "groups": []}).groups == ()
    with pytest.raises(ProtocolError, match="groups"):
        Schedule.from_wire({**s.to_wire(), "groups": [3, 0]})


@pytest.mark.timeout(150)
@pytest.mark.parametrize("groups", [2, 3])
def test_pipelined_members_equal_their_single_runs(
    tmp_path, rom_file, load_singles, groups
) -> None:
    # 5 members, loads interleaved so that every group mixes cases; 3 groups: 2, 2, 1
    which = [0, 1, 2, 1, 0]
    cases = [
        _case(tmp_path, rom_file, f"m{b}", extra=LOADS[i], placement=SPAWN)
        for b, i in enumerate(which)
    ]
    results = run_ensemble(cases, groups=groups)
    for b, (i, r) in enumerate(zip(which, results, strict=True)):
        assert r.status == "completed", b
        _assert_same(load_singles[i], read_results(r.rundir))
    assert not serve_children()


@pytest.mark.timeout(120)
def test_killed_fluid_stops_a_pipelined_run_keeping_the_steps_all_groups_completed(
    tmp_path, rom_file
) -> None:
    cases = [
        _case(tmp_path, rom_file, f"f{b}", steps=200_000, extra=LOADS[b], placement=SPAWN)
        for b in range(3)
    ]
    thread, box = in_thread(lambda: run_ensemble(cases, groups=2))
    results = [tmp_path / f"f{b}" / "results.h5" for b in range(3)]
    try:
        deadline = time.monotonic() + 60
        while (
            not all(p.exists() for p in results)
            and time.monotonic() < deadline
            and thread.is_alive()
        ):
            time.sleep(0.02)
        time.sleep(0.5)  # well into the steps
        assert thread.is_alive(), box
        err, took = signal_and_wait("fluid", signal.SIGKILL, thread, box)
        assert isinstance(err, ComponentDiedError), box
        assert err.component == "fluid" and err.step is not None and err.step > 0
        assert "'fluid'" in str(err) and f"step {err.step}" in str(err)
        assert took <= 5.0
        for p in results:  # every member: all steps of all groups up to the failure
            got = read_results(p.parent)
            assert got.attrs["status"] == "failed"
            assert got.rows - 1 == err.step
        assert not serve_children(), "a component process was left behind"
    finally:
        kill_children(thread)


@pytest.mark.timeout(90)
def test_groups_that_do_not_split_the_ensemble_are_rejected_naming_them(
    tmp_path, rom_file, monkeypatch
) -> None:
    from orchestrator.transport import ensemble

    monkeypatch.setattr(ensemble, "group_sizes", lambda size, groups: (2, 2))
    cases = [_case(tmp_path, rom_file, f"g{b}", placement=SPAWN) for b in range(3)]
    with pytest.raises(ProtocolError, match=r"schedule groups \[2, 2\] do not split the ensemble"):
        run_ensemble(cases, groups=2)
    assert not serve_children()


@pytest.mark.timeout(90)
def test_grouped_schedules_chain_at_segment_boundaries_bit_for_bit(
    tmp_path, rom_file, load_singles
) -> None:
    """Schedules of 100 steps (checkpoint segments), 2 uneven groups: each ends
    with both groups at the same step, the next one picks up the messages the
    leader published at its end, and the states between schedules (what a
    checkpoint takes) are the single runs' states at that step."""
    import numpy as np

    from orchestrator.assembly import fluid_setup, make_rom, structure_setup
    from orchestrator.transport.distributed import Cluster, StreamingLooseScheme

    cases = [_case(tmp_path, rom_file, f"c{b}", extra=LOADS[b], placement=SPAWN) for b in range(3)]
    rom = make_rom(cases[0])
    with Cluster(cases[0]) as cluster:
        s, f = cluster.handles["structure"], cluster.handles["fluid"]
        s.ensemble(3)
        f.ensemble(3)
        static = f.initialize({"members": [fluid_setup(c, rom.nodes) for c in cases]})
        kin0 = s.initialize(
            {
                "members": [
                    structure_setup(c, {k: v[b] for k, v in static.items()}, rom.n_modes)
                    for b, c in enumerate(cases)
                ]
            }
        )
        dt = cases[0].time.dt
        scheme = StreamingLooseScheme(cluster, kin0, STEPS, 100, groups=(2, 1))
        q = []
        for k in range(STEPS):
            q.append(np.array(scheme.advance(k, k * dt, dt)["q"]))
            if (k + 1) % 100 == 0 and k + 1 < STEPS:
                full = scheme.get_state()["kinematics"]  # the structure's outputs, joined
                assert full["q"].tobytes() == q[-1].tobytes()
                # w, which the steps skipped (piston theory reads dwdx, dwdt),
                # is there for the checkpoint: the mode shapes times q
                w = np.asarray(full["w"])
                assert w.shape == (3, rom.n_nodes)
                np.testing.assert_allclose(w, q[-1] @ rom.phi.T, rtol=1e-12, atol=1e-18)
    got = np.stack(q)  # (steps, B, n)
    for b in range(3):
        assert got[:, b].tobytes() == load_singles[b].q[1:].tobytes(), b
    assert not serve_children()


def _structure_group(rom, size: int, start: int, **kwargs):
    """Members ``start .. size - 1`` of an in-process ensemble of structures
    (all named ``"structure"``, as in a run), stepped once so that the batched
    C step is the one in use."""
    from components.structure.component import StructureComponent
    from orchestrator.transport.ensemble import Ensemble

    members = []
    for b in range(size):
        c = StructureComponent(rom, **kwargs)
        c.initialize({"delta_T": 2.0 * b, "p_c": 50e3 + 100.0 * b})
        members.append(c)
    group = Ensemble(members).group(start, size)
    p = np.full((group.size, rom.n_nodes), 49e3)
    group.step(0.0, 1e-5, {"p": p})
    return group, p


def test_a_failing_member_of_a_batched_group_is_named_by_its_ensemble_index(
    rc19_rom_calibrated,
) -> None:
    """Member 9 of 12 is the 4th of group 6..11: a NaN pressure and a Newton
    failure name member 9 (not the batch-local point 3) with the step."""
    from components.errors import ConvergenceError, NonFiniteError

    group, p = _structure_group(rc19_rom_calibrated, 12, 6, max_iter=3)
    bad = p.copy()
    bad[3, 17] = np.nan
    with pytest.raises(NonFiniteError, match=r"ensemble member 9: .*input 'p' is NaN") as info:
        group.step(1e-5, 1e-5, {"p": bad})
    assert info.value.step == 1 and "point" not in str(info.value)
    bad = p.copy()
    bad[3] += 1e9  # 1 GPa: Newton needs more than 3 iterations
    with pytest.raises(ConvergenceError, match=r"ensemble member 9: ") as info:
        group.step(1e-5, 1e-5, {"p": bad})
    assert "point 3" not in str(info.value)
    # a later located error keeps the member's name
    assert "ensemble member 9" in str(info.value.locate(5, 5e-5, replace=True))


def test_an_ensemble_steps_only_the_outputs_used_where_its_members_can(
    rc19_rom_calibrated,
) -> None:
    """A structure ensemble (batched step with ``outputs``) skips ``w`` when the
    caller uses only the rest, and ``outputs()`` gives it back bit for bit; a
    fluid ensemble cannot select and returns everything."""
    from components.fluid.component import FluidComponent
    from orchestrator.assembly import make_fluid_model
    from orchestrator.case import parse_case

    lean, _ = _structure_group(rc19_rom_calibrated, 6, 0)
    whole, p = _structure_group(rc19_rom_calibrated, 6, 0)
    assert lean.selects_outputs
    got = lean.step(1e-5, 1e-5, {"p": p}, outputs=("dwdx", "dwdt", "q", "qdot"))
    want = whole.step(1e-5, 1e-5, {"p": p})
    assert "w" not in got and got["dwdx"].tobytes() == want["dwdx"].tobytes()
    assert lean.outputs()["w"].tobytes() == want["w"].tobytes()
    from orchestrator.transport.ensemble import Ensemble

    fluid = Ensemble([FluidComponent(make_fluid_model(parse_case(""))) for _ in range(2)])
    assert not fluid.selects_outputs
