"""The fluid component and the model registry, user models included."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from components.contract import Component
from components.errors import NonFiniteError, ProtocolError, SetupError, SimulationError
from components.fluid.component import FluidComponent
from components.fluid.flow import FlowConditions
from components.fluid.linearization import jacobian, linear_coefficients
from components.fluid.registry import available_models, make_model, register_model

FLOW = FlowConditions.from_total()
x, y = np.meshgrid(np.linspace(0, 0.254, 41), np.linspace(0, 0.127, 21), indexing="ij")
NODES = np.column_stack([x.ravel(), y.ravel()])
N = NODES.shape[0]
DATA = Path(__file__).parent / "data"


def kin(shape=(N,), seed=0):
    rng = np.random.default_rng(seed)
    return {
        "w": 1e-3 * rng.standard_normal(shape),
        "dwdx": 1e-2 * rng.standard_normal(shape),
        "dwdt": 2.0 * rng.standard_normal(shape),
    }


@pytest.fixture
def user_path(monkeypatch):
    monkeypatch.syspath_prepend(str(DATA))


def component(name="enriched", **opts):
    comp = FluidComponent(make_model(name, FLOW, opts))
    static = comp.initialize({"nodes": NODES})
    return comp, static


# -- registry -------------------------------------------------------------------


def test_builtin_models_and_orders():
    assert {"classical", "enriched"} <= set(available_models())
    for name, orders in (("classical", (1, 2, 3)), ("enriched", (1, 2))):
        for order in orders:
            model = make_model(name, FLOW, {"order": order})
            assert model.order == order and model.name == name


def test_unknown_model_name():
    with pytest.raises(SetupError, match=r"unknown fluid model 'vortex-lattice'.*classical") as err:
        make_model("vortex-lattice", FLOW)
    assert err.value.field == "fluid.model"


@pytest.mark.parametrize(
    "path, message",
    [
        ("no_such_package.models:Model", "cannot import module 'no_such_package.models'"),
        ("fluid_user_model:Missing", "has no attribute 'Missing'"),
        ("fluid_user_model:", "must look like 'package.module:Class'"),
        ("fluid_user_model:NoPressure", r"without \['pressure'\]"),
    ],
)
def test_unresolvable_import_path(user_path, path, message):
    with pytest.raises(SetupError, match=message) as err:
        make_model(path, FLOW)
    assert err.value.field == "fluid.model"


def test_unknown_and_bad_options_are_named():
    with pytest.raises(SetupError, match="unknown option for model 'classical'") as err:
        make_model("classical", FLOW, {"oder": 2})
    assert err.value.field == "fluid.options.oder"
    with pytest.raises(SetupError) as err:
        make_model("enriched", FLOW, {"order": 0})
    assert err.value.field == "fluid.options.order"
    with pytest.raises(SetupError) as err:
        make_model("enriched", FLOW, {"boundary_layer": {"trip": 0.4}})
    assert err.value.field == "fluid.options.boundary_layer"


def test_user_model_by_import_path_runs_through_the_component(user_path):
    model = make_model("fluid_user_model:SimpleWave", FLOW, {"scale": 1.0})
    comp = FluidComponent(model)
    static = comp.initialize({"nodes": NODES})
    np.testing.assert_array_equal(static["p_l"], FLOW.p_inf)
    assert "T_aw" not in static
    inputs = kin()
    p = comp.step(0.0, 1e-5, inputs)["p"]
    g, a = FLOW.gamma, FLOW.a_inf
    vn = FLOW.U_inf * inputs["dwdx"] + inputs["dwdt"]
    np.testing.assert_allclose(p, FLOW.p_inf * (1 + 0.5 * (g - 1) * vn / a) ** (2 * g / (g - 1)))
    assert comp.describe().meta["model"] == "simple-wave"
    # Its linearization at rest is first-order (Lighthill) piston theory: c1 = 1.
    L1, L2 = linear_coefficients(model, N)
    np.testing.assert_allclose(L2, g * FLOW.p_inf / a, rtol=1e-12)
    np.testing.assert_allclose(L1, g * FLOW.p_inf * FLOW.U_inf / a, rtol=1e-12)


def test_duck_typed_user_model_without_jacobian(user_path):
    model = make_model("fluid_user_model:DuckTypedSimpleWave", FLOW)
    comp = FluidComponent(model)
    comp.initialize({"nodes": NODES})
    inputs = kin(seed=2)
    ref = make_model("fluid_user_model:SimpleWave", FLOW)
    ref.bind(NODES)
    np.testing.assert_array_equal(comp.step(0.0, 1e-5, inputs)["p"], ref.pressure(**inputs))
    fd = jacobian(model, **inputs)  # no jacobian: finite differences
    exact = ref.jacobian(**inputs)
    np.testing.assert_allclose(fd[0], exact[0], rtol=1e-6)
    np.testing.assert_allclose(fd[1], exact[1], rtol=1e-6)


def test_register_model_by_name(user_path):
    from fluid_user_model import SimpleWave

    register_model("simple-wave-test", SimpleWave)
    assert isinstance(make_model("simple-wave-test", FLOW), SimpleWave)
    with pytest.raises(SetupError):
        register_model("bad:name", SimpleWave)


# -- component ------------------------------------------------------------------


def test_component_implements_the_contract():
    comp, static = component("enriched", order=2)
    assert isinstance(comp, Component)
    assert set(static) == {"p_l", "T_aw"} and static["p_l"].shape == (N,)
    desc = comp.describe()
    # piston theory reads the slope and the velocity only (v_n = U w' + ẇ)
    assert [(f.name, f.shape, f.unit) for f in desc.reads] == [
        ("dwdx", (N,), "1"),
        ("dwdt", (N,), "m/s"),
    ]
    assert [(f.name, f.shape, f.unit) for f in desc.writes] == [("p", (N,), "Pa")]
    _, classical = component("classical", order=1)
    assert set(classical) == {"p_l"}


def test_step_equals_model_pressure_single_and_batched():
    comp, _ = component("enriched", order=2)
    inputs = kin()
    p = comp.step(0.0, 1e-5, inputs)["p"]
    np.testing.assert_array_equal(p, comp.model.pressure(**inputs))
    batch = kin((3, N), seed=5)
    pb = comp.step(1e-5, 1e-5, batch)["p"]
    assert pb.shape == (3, N)
    np.testing.assert_array_equal(pb[1], comp.model.pressure(*(batch[k][1] for k in batch)))
    # Each call returns a fresh array.
    p2 = comp.step(2e-5, 1e-5, kin(seed=9))["p"]
    assert p2 is not p and not np.shares_memory(p, p2)
    # Float32 and integer inputs are accepted and promoted.
    ints = {k: np.zeros(N, dtype=np.int32) for k in ("w", "dwdx", "dwdt")}
    np.testing.assert_array_equal(comp.step(0.0, 1e-5, ints)["p"], comp.model.bind(NODES)["p_l"])


def test_state_round_trip_and_mismatch():
    comp, _ = component("enriched", order=2)
    for k in range(3):
        comp.step(k * 1e-5, 1e-5, kin(seed=k))
    snap = comp.get_state()
    assert snap["steps"] == 3 and snap["n_nodes"] == N
    other, _ = component("enriched", order=2)
    other.set_state(snap)
    assert other.get_state() == snap
    inputs = kin(seed=11)
    np.testing.assert_array_equal(
        other.step(3e-5, 1e-5, inputs)["p"], comp.step(3e-5, 1e-5, inputs)["p"]
    )
    classical, _ = component("classical", order=2)
    with pytest.raises(SetupError, match="state.model"):
        classical.set_state(snap)
    shifted = FluidComponent(
        make_model("enriched", FLOW, {"boundary_layer": {"trip_distance": 0.3}})
    )
    shifted.initialize({"nodes": NODES})
    with pytest.raises(SetupError, match="different static fields"):
        shifted.set_state(snap)


@pytest.mark.parametrize(
    "setup, message",
    [
        ({}, "missing"),
        ({"nodes": np.zeros((5, 3))}, r"shape \(N, 2\)"),
        ({"nodes": np.array([[0.0, 0.0], [np.nan, 0.1]])}, "node 1 has a NaN"),
        ({"nodes": np.array([["a", "b"]])}, "real numbers"),
    ],
)
def test_bad_nodes(setup, message):
    comp = FluidComponent(make_model("classical", FLOW))
    with pytest.raises(SetupError, match=message) as err:
        comp.initialize(setup)
    assert err.value.field == "fluid.nodes"


def test_bad_step_inputs_name_the_field():
    comp, _ = component("classical", order=2)
    good = kin()
    with pytest.raises(ProtocolError, match="'dwdt' is missing"):
        comp.step(0.0, 1e-5, {"w": good["w"], "dwdx": good["dwdx"]})
    with pytest.raises(ProtocolError, match=r"'dwdx' has shape \(860,\)"):
        comp.step(0.0, 1e-5, {**good, "dwdx": good["dwdx"][:-1]})
    with pytest.raises(ProtocolError, match="'dwdt' must be real numbers"):
        comp.step(0.0, 1e-5, {**good, "dwdt": good["dwdt"].astype(complex)})
    with pytest.raises(ProtocolError, match="input shapes differ"):
        comp.step(0.0, 1e-5, {**good, "dwdt": np.zeros((2, N))})
    # piston theory does not read w: a malformed one is ignored, not checked
    # (a model that reads w has it checked: tests/test_fluid_reads.py)
    p = comp.step(0.0, 1e-5, good)["p"]
    ignored = comp.step(0.0, 1e-5, {**good, "w": np.zeros((2, 7), dtype=complex)})["p"]
    assert ignored.tobytes() == p.tobytes()
    nan = good["dwdt"].copy()
    nan[17] = np.nan
    with pytest.raises(NonFiniteError, match="'dwdt' is NaN or infinite at node 17") as err:
        comp.step(2e-5, 1e-5, {**good, "dwdt": nan})
    assert err.value.component == "fluid" and err.value.time == 2e-5
    inf = good["dwdx"].copy()
    inf[3] = np.inf
    with pytest.raises(NonFiniteError, match="'dwdx' is NaN or infinite at node 3"):
        comp.step(0.0, 1e-5, {**good, "dwdx": inf})


def test_non_positive_pressure_stops_the_run():
    comp, _ = component("classical", order=1)
    inputs = kin()
    inputs["dwdt"][10] = -FLOW.a_inf  # v_n / a = -1: first-order p < 0
    with pytest.raises(SimulationError, match="non-positive pressure .* at node 10"):
        comp.step(0.0, 1e-5, inputs)


def test_lifecycle_errors():
    comp = FluidComponent(make_model("classical", FLOW))
    with pytest.raises(SimulationError, match="before initialize"):
        comp.step(0.0, 1e-5, kin())
    comp.initialize({"nodes": NODES})
    comp.terminate()
    with pytest.raises(SimulationError, match="after terminate"):
        comp.step(0.0, 1e-5, kin())
    with pytest.raises(SetupError, match="has no bind"):
        FluidComponent(object())


def test_step_batch_is_bit_identical_to_member_steps():
    members = [component("enriched", order=2)[0] for _ in range(4)]
    refs = [component("enriched", order=2)[0] for _ in range(4)]
    batch = kin((4, N), seed=21)
    p = FluidComponent.step_batch(members, 0.0, 1e-5, batch)["p"]
    assert p.shape == (4, N)
    for i, ref in enumerate(refs):
        row = ref.step(0.0, 1e-5, {k: v[i] for k, v in batch.items()})["p"]
        np.testing.assert_array_equal(p[i], row)
        assert members[i].get_state() == ref.get_state()
    # Differently configured members are evaluated one by one, same result.
    mixed = [members[0], component("classical", order=1)[0]]
    two = {k: v[:2] for k, v in batch.items()}
    p2 = FluidComponent.step_batch(mixed, 1e-5, 1e-5, two)["p"]
    np.testing.assert_array_equal(p2[1], mixed[1].model.pressure(*(two[k][1] for k in two)))


def test_step_batch_failure_names_the_field_and_books_nothing():
    members = [component("classical", order=2)[0] for _ in range(3)]
    batch = kin((3, N), seed=4)
    batch["dwdx"][2, 7] = np.nan
    with pytest.raises(NonFiniteError, match="'dwdx' is NaN or infinite at node 7"):
        FluidComponent.step_batch(members, 0.0, 1e-5, batch)
    assert all(m.get_state()["steps"] == 0 for m in members)
