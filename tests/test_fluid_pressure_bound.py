"""The pressure lower bound of piston theory, and the fluid component's checks that rely on it."""

from __future__ import annotations

import numpy as np
import pytest

from components.errors import NonFiniteError, SimulationError
from components.fluid.component import FluidComponent
from components.fluid.flow import FlowConditions
from components.fluid.registry import make_model

FLOW = FlowConditions.from_total()
x, y = np.meshgrid(np.linspace(0, 0.254, 41), np.linspace(0, 0.127, 21), indexing="ij")
NODES = np.column_stack([x.ravel(), y.ravel()])
N = NODES.shape[0]


@pytest.mark.parametrize("name", ["classical", "enriched"])
def test_second_order_bound_is_the_parabola_vertex(name):
    model = make_model(name, FLOW, {"order": 2})
    model.bind(NODES)
    bound = model.pressure_lower_bound
    assert 0.0 < bound < FLOW.p_inf * 10
    # sweep v_n through the vertex at every node: p never goes below the bound,
    # and the sampled minimum reaches it (the vertex is inside the sweep)
    c1, c2, _ = model.coefficient_arrays()
    a = FLOW.a_inf
    lowest = np.inf
    for s in np.linspace(-3.0, 1.0, 801):  # v_n / a
        p = model.pressure(np.zeros(N), np.zeros(N), np.full(N, s * a))
        assert p.min() >= bound * (1 - 1e-12)
        lowest = min(lowest, p.min())
    assert lowest == pytest.approx(bound, rel=1e-4)
    # classical piston theory: p_min / p_inf = 1 - gamma c1^2 / (4 c2) (vertex of Eq. 1)
    if name == "classical":
        g = FLOW.gamma
        expect = FLOW.p_inf * (1 - g * c1[0] ** 2 / (4 * c2[0]))
        assert bound == pytest.approx(expect, rel=1e-12)


@pytest.mark.parametrize("opts", [{"order": 1}, {"order": 3, "c3": "classical"}])
def test_linear_and_cubic_pressure_have_no_bound(opts):
    model = make_model("classical", FLOW, opts)
    model.bind(NODES)
    assert model.pressure_lower_bound == -np.inf


def test_bounded_model_still_catches_non_finite_and_other_models_non_positive():
    rng = np.random.default_rng(1)
    good = {
        "w": 1e-3 * rng.standard_normal(N),
        "dwdx": 1e-2 * rng.standard_normal(N),
        "dwdt": 2.0 * rng.standard_normal(N),
    }
    comp = FluidComponent(make_model("enriched", FLOW, {"order": 2}))
    comp.initialize({"nodes": NODES})
    for bad in (np.nan, np.inf, -np.inf):
        dwdt = good["dwdt"].copy()
        dwdt[5] = bad
        with pytest.raises(NonFiniteError, match="'dwdt' is NaN or infinite at node 5"):
            comp.step(0.0, 1e-5, {**good, "dwdt": dwdt})
    # order 1 has no bound: a non-positive pressure is still caught
    comp1 = FluidComponent(make_model("enriched", FLOW, {"order": 1}))
    comp1.initialize({"nodes": NODES})
    dwdt = good["dwdt"].copy()
    dwdt[7] = -2 * FLOW.a_inf
    with pytest.raises(SimulationError, match="non-positive pressure .* at node 7"):
        comp1.step(0.0, 1e-5, {**good, "dwdt": dwdt})


@pytest.mark.parametrize(
    "name, opts",
    [
        ("classical", {"order": 1}),
        ("enriched", {"order": 2}),
        ("classical", {"order": 3, "c3": "classical"}),
    ],
)
def test_compiled_pressure_is_bit_for_bit_the_numpy_one(name, opts):
    model = make_model(name, FLOW, opts)
    model.bind(NODES)
    if model._fast is None:
        pytest.skip("no C compiler: the numpy path is the only one")
    rng = np.random.default_rng(2)
    w, dwdx, dwdt = 1e-3 * rng.standard_normal((3, N)) * np.array([[1], [10], [2000]])
    fast = model.pressure(w, dwdx, dwdt)
    ref = model.pressure(w, dwdx, dwdt, out=np.empty(N))  # out= takes the numpy path
    np.testing.assert_array_equal(fast, ref)
    assert fast is not model.pressure(w, dwdx, dwdt)  # a new array each call
    # the batched (B, N) evaluation (one C call) is row by row the same bits,
    # and so is the numpy path on the batch (out=)
    rows = 1e-3 * rng.standard_normal((3, 4, N)) * np.array([1, 10, 2000])[:, None, None]
    rows[:, 2] = w, dwdx, dwdt
    batch = model.pressure(*rows)
    assert batch.shape == (4, N) and model.verified is batch
    np.testing.assert_array_equal(batch[2], fast)
    for i in range(4):
        np.testing.assert_array_equal(batch[i], model.pressure(*rows[:, i]))
    np.testing.assert_array_equal(batch, model.pressure(*rows, out=np.empty((4, N))))
    # a non-contiguous batch (a column slice) gives the same bits as its copy
    wide = np.repeat(rows, 2, axis=2)[:, :, ::2]
    np.testing.assert_array_equal(model.pressure(*wide), batch)
    # one bad value anywhere in the batch: not verified
    bad_rows = rows.copy()
    bad_rows[2, 3, N - 1] = np.nan
    model.pressure(*bad_rows)
    assert model.verified is None
    # the C pass checks its result: finite and > 0 is "verified", anything else not
    p = model.pressure(w, dwdx, dwdt)
    assert model.verified is p
    # (order 2 is positive for any finite v_n; orders 1 and 3 go negative)
    for bad in (np.nan, np.inf, -np.inf) + ((-1e9,) if opts["order"] != 2 else ()):
        x = dwdt.copy()
        x[9] = bad
        model.pressure(w, dwdx, x)
        assert model.verified is None
