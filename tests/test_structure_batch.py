"""The ensemble's batched structure step (``StructureComponent.step_batch``,
one ``rs_step_batch`` C call for all members): bit for bit each member's own
fused step for both integrators and for batch sizes that use every blocking
path of the C loops, and all or nothing when one member fails."""

from __future__ import annotations

import numpy as np
import pytest

from components.errors import ConvergenceError, NonFiniteError
from components.structure.component import StructureComponent

DT = 1e-5


@pytest.fixture(scope="module")
def rom(rc19_rom_calibrated):
    return rc19_rom_calibrated


def _members(rom, B, integrator="newmark", **kwargs):
    q0 = np.zeros(rom.n_modes)
    q0[0] = 0.7 * rom.thickness / np.abs(rom.phi[:, 0]).max()
    q0[1] = -0.2 * q0[0]
    members = []
    for b in range(B):
        c = StructureComponent(rom, integrator=integrator, name=f"member{b}", **kwargs)
        s = b / max(B - 1, 1)
        c.initialize({"delta_T": 20.0 * s, "p_c": 50e3 + 2e3 * s, "q0": q0 * (1 + 0.1 * s)})
        members.append(c)
    return members


def _pressures(rom, B, k):
    """(B, N) travelling waves, Pa, a different phase and level per member."""
    x = rom.nodes[:, 0] / rom.length
    b = np.arange(B)[:, None]
    return 48.7e3 + 100.0 * b + 900.0 * np.sin(2 * np.pi * (2 * x - 250.0 * k * DT) + 0.3 * b)


@pytest.mark.parametrize("integrator", ["newmark", "energy"])
@pytest.mark.parametrize("B", [1, 6, 21])
def test_batch_is_bitwise_each_members_step(rom, integrator, B):
    """B = 6 takes the four-wide loops, B = 21 the 8-wide ones where the CPU
    has them (five blocks of four members sharing each row of -T, and one
    member alone); a p_c change and a dt change mid-run go through the same
    per-member arithmetic."""
    batch, alone = _members(rom, B, integrator), _members(rom, B, integrator)
    n_steps = 12
    for k in range(n_steps):
        P = _pressures(rom, B, k)
        inputs = {"p": P}
        if k == 5:
            inputs["p_c"] = 50.5e3 + 10.0 * np.arange(B)[:, None]
        dt = 2 * DT if k >= 8 else DT
        out = StructureComponent.step_batch(batch, k * DT, dt, inputs)
        assert out["w"].shape == (B, rom.n_nodes) and out["qdot"].shape == (B, rom.n_modes)
        for b, c in enumerate(alone):
            o = c.step(k * DT, dt, {name: v[b] for name, v in inputs.items()})
            for name in o:
                assert np.array_equal(out[name][b], o[name]), (k, b, name)
        del out
    for a, b in zip(batch, alone, strict=True):
        sa, sb = a.get_state(), b.get_state()
        assert sa["n_steps"] == sb["n_steps"] == n_steps and sa["t"] == sb["t"]
        assert sa["dt"] == sb["dt"] == 2 * DT and sa["p_c"] == sb["p_c"]
        for key in ("q", "v", "a"):
            assert np.array_equal(sa[key], sb[key]), key
        assert a._integ.last_iterations == b._integ.last_iterations >= 1


def test_outputs_held_by_the_caller_stay_as_they_were(rom):
    """Every step returns a fresh outputs array: a kept result, or a single
    kept field, is never overwritten."""
    B = 9
    batch = _members(rom, B)
    first = StructureComponent.step_batch(batch, 0.0, DT, {"p": _pressures(rom, B, 0)})
    kept = {k: v.copy() for k, v in first.items()}
    second = StructureComponent.step_batch(batch, DT, DT, {"p": _pressures(rom, B, 1)})
    for k, v in first.items():
        assert np.array_equal(v, kept[k]), k
    w2 = second["w"]
    w2_kept = w2.copy()
    del second
    third = StructureComponent.step_batch(batch, 2 * DT, DT, {"p": _pressures(rom, B, 2)})
    assert np.array_equal(w2, w2_kept) and not np.array_equal(third["w"], w2)
    for k, v in first.items():
        assert np.array_equal(v, kept[k]), k


def test_unaligned_pressure_from_the_wire(rom):
    """A (B, N) pressure read with np.frombuffer at an odd byte offset (as a
    msgpack payload may give it) is not aligned: it is copied before the C
    call, and the step is bit for bit that of the aligned array."""
    B = 6
    batch, ref = _members(rom, B), _members(rom, B)
    for k in range(3):
        P = _pressures(rom, B, k)
        raw = bytearray(1 + P.nbytes)
        raw[1:] = P.tobytes()
        wire = np.frombuffer(raw, dtype=np.float64, offset=1).reshape(B, rom.n_nodes)
        assert not wire.flags.aligned and np.array_equal(wire, P)
        out = StructureComponent.step_batch(batch, k * DT, DT, {"p": wire})
        expected = StructureComponent.step_batch(ref, k * DT, DT, {"p": P})
        for name in expected:
            assert np.array_equal(out[name], expected[name]), (k, name)


def _snapshot(members):
    return [m.get_state() for m in members]


def _unchanged(members, before):
    for m, s in zip(members, before, strict=True):
        now = m.get_state()
        assert now["n_steps"] == s["n_steps"] and now["t"] == s["t"]
        for key in ("q", "v", "a"):
            assert np.array_equal(now[key], s[key]), (m.name, key)


def test_a_failing_member_fails_the_batch_and_moves_no_one(rom):
    """A NaN pressure of member 5 (of 9) and a Newton failure of member 6 each
    raise naming that member and the step; no member advances; the batch then
    goes on bit for bit."""
    B = 9
    batch, alone = _members(rom, B, max_iter=3), _members(rom, B, max_iter=3)
    for k in range(3):
        P = _pressures(rom, B, k)
        StructureComponent.step_batch(batch, k * DT, DT, {"p": P})
        for b, c in enumerate(alone):
            c.step(k * DT, DT, {"p": P[b]})
    before = _snapshot(batch)
    P = _pressures(rom, B, 3)
    bad = P.copy()
    bad[5, 17] = np.nan
    with pytest.raises(NonFiniteError, match="input 'p' is NaN") as info:
        StructureComponent.step_batch(batch, 3 * DT, DT, {"p": bad})
    assert info.value.component == "member5" and info.value.step == 3
    _unchanged(batch, before)
    bad = P.copy()
    bad[6] += 1e9  # 1 GPa: Newton needs 5 iterations, the others 2
    with pytest.raises(ConvergenceError) as info:
        StructureComponent.step_batch(batch, 3 * DT, DT, {"p": bad})
    assert info.value.component == "member6" and info.value.step == 3
    _unchanged(batch, before)
    out = StructureComponent.step_batch(batch, 3 * DT, DT, {"p": P})
    for b, c in enumerate(alone):
        o = c.step(3 * DT, DT, {"p": P[b]})
        assert np.array_equal(out["w"][b], o["w"]) and np.array_equal(out["q"][b], o["q"])


def test_outputs_the_caller_does_not_use_are_skipped_and_given_afterwards(rom):
    """``outputs`` without ``w``: the batched step leaves ``w`` out and every
    other field has the bits of the whole step; each member's ``outputs()``
    then gives the whole outputs, ``w`` with the bits the whole step gave."""
    B = 9
    lean, whole = _members(rom, B), _members(rom, B)
    used = ("dwdx", "dwdt", "q", "qdot")
    for k in range(4):
        P = _pressures(rom, B, k)
        got = StructureComponent.step_batch(lean, k * DT, DT, {"p": P}, outputs=used)
        want = StructureComponent.step_batch(whole, k * DT, DT, {"p": P})
        assert set(got) == set(used)
        for name in used:
            assert np.array_equal(got[name], want[name]), (k, name)
    for b, m in enumerate(lean):
        o = m.outputs()
        for name in want:
            assert np.array_equal(o[name], want[name][b]), (b, name)
