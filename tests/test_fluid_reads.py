"""A fluid model declares the kinematic fields it reads (``FluidModel.reads``):
piston theory reads only the slope and the velocity (v_n = U w' + ẇ), gets
``w = None`` from the fluid component and the same bits with or without ``w``;
a model that reads ``w`` still gets it; a distributed run sends the fluid
exactly the fields it declared; a bad declaration is refused naming the field."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from components.contract import Description, FieldSpec
from components.errors import NonFiniteError, ProtocolError, SetupError
from components.fluid.component import FluidComponent
from components.fluid.flow import FlowConditions
from components.fluid.linearization import finite_difference_jacobian, linear_coefficients
from components.fluid.model import FluidModel, declared_reads
from components.fluid.registry import make_model

FLOW = FlowConditions.from_total()
x, y = np.meshgrid(np.linspace(0, 0.254, 41), np.linspace(0, 0.127, 21), indexing="ij")
NODES = np.column_stack([x.ravel(), y.ravel()])
N = NODES.shape[0]
PISTON = [
    ("classical", {"order": 1}),
    ("classical", {"order": 2}),
    ("classical", {"order": 3, "c3": "classical"}),
    ("enriched", {"order": 1}),
    ("enriched", {"order": 2}),
]


class FoundationPiston(FluidModel):
    """First-order (Lighthill) piston theory plus a linear foundation stiffness:
    ``p = p∞ + γ p∞ v_n / a∞ + stiffness * w`` (``tests.test_fluid_reads:FoundationPiston``).

    The ``stiffness * w`` term (Pa/m) is an elastic foundation on the flow
    side, the simplest load that depends on the displacement itself: this
    model reads all three fields.
    """

    name = "foundation-piston"

    def __init__(self, flow: FlowConditions, stiffness: float = 1.0e6) -> None:
        self.flow, self.stiffness = flow, float(stiffness)

    def bind(self, nodes: np.ndarray) -> dict[str, np.ndarray]:
        self._a1 = self.flow.gamma * self.flow.p_inf / self.flow.a_inf
        return {"p_l": np.full(nodes.shape[0], self.flow.p_inf)}

    def pressure(self, w, dwdx, dwdt, out=None):  # noqa: ANN001, ANN201
        vn = self.flow.U_inf * dwdx + dwdt
        return np.add(self.flow.p_inf + self._a1 * vn, self.stiffness * w, out=out)


def kin(shape=(N,), seed=0):
    rng = np.random.default_rng(seed)
    return {
        "w": 1e-3 * rng.standard_normal(shape),
        "dwdx": 1e-2 * rng.standard_normal(shape),
        "dwdt": 2.0 * rng.standard_normal(shape),
    }


def bound(name, **opts):
    comp = FluidComponent(make_model(name, FLOW, opts))
    comp.initialize({"nodes": NODES})
    return comp


# -- piston theory does not read w ------------------------------------------------


@pytest.mark.parametrize("name, opts", PISTON)
def test_piston_models_read_slope_and_velocity_only(name, opts):
    comp = bound(name, **opts)
    assert comp.model.reads == ("dwdx", "dwdt") == comp.reads
    assert [(f.name, f.shape, f.unit) for f in comp.describe().reads] == [
        ("dwdx", (N,), "1"),
        ("dwdt", (N,), "m/s"),
    ]


@pytest.mark.parametrize("name, opts", PISTON)
@pytest.mark.parametrize("shape", [(N,), (5, N)], ids=["single", "batch"])
def test_piston_pressure_is_the_same_with_and_without_w(name, opts, shape):
    comp = bound(name, **opts)
    inputs = kin(shape, seed=3)
    without = {k: inputs[k] for k in ("dwdx", "dwdt")}
    p = comp.step(0.0, 1e-5, without)["p"]
    assert p.shape == shape
    assert comp.step(0.0, 1e-5, inputs)["p"].tobytes() == p.tobytes()
    # a w the model does not read is not even looked at
    junk = {**inputs, "w": np.full((2, 3), np.nan)}
    assert comp.step(0.0, 1e-5, junk)["p"].tobytes() == p.tobytes()
    assert comp.model.pressure(None, without["dwdx"], without["dwdt"]).tobytes() == p.tobytes()
    analytic = comp.model.jacobian(None, without["dwdx"], without["dwdt"])
    with_w = comp.model.jacobian(inputs["w"], inputs["dwdx"], inputs["dwdt"])
    for a, b in zip(analytic, with_w, strict=True):
        assert a.tobytes() == b.tobytes()


def test_piston_pressure_without_w_is_linear_piston_theory():
    """Order 1, Van Dyke's c1: p = p∞ + γ p∞ M/sqrt(M²-1) v_n/a∞ (Eq. 1 at first order)."""
    comp = bound("classical", order=1)
    inputs = kin(seed=8)
    p = comp.step(0.0, 1e-5, {"dwdx": inputs["dwdx"], "dwdt": inputs["dwdt"]})["p"]
    m = FLOW.mach
    vn = FLOW.U_inf * inputs["dwdx"] + inputs["dwdt"]
    exact = FLOW.p_inf * (1.0 + FLOW.gamma * m / np.sqrt(m * m - 1.0) * vn / FLOW.a_inf)
    np.testing.assert_allclose(p, exact, rtol=1e-13)


def test_step_batch_with_and_without_w_is_bit_identical_to_member_steps():
    members = [bound("enriched", order=2) for _ in range(4)]
    refs = [bound("enriched", order=2) for _ in range(4)]
    batch = kin((4, N), seed=21)
    without = {k: batch[k] for k in ("dwdx", "dwdt")}
    p = FluidComponent.step_batch(members, 0.0, 1e-5, without)["p"]
    # a w of another shape is ignored too (it is not read)
    p_w = FluidComponent.step_batch(members, 1e-5, 1e-5, {**batch, "w": np.zeros(3)})["p"]
    assert p.tobytes() == p_w.tobytes()
    for i, ref in enumerate(refs):
        row = ref.step(0.0, 1e-5, {k: v[i] for k, v in without.items()})["p"]
        assert p[i].tobytes() == row.tobytes()
    assert all(m.get_state()["steps"] == 2 for m in members)
    # member by member (differently configured members): the same
    mixed = [bound("enriched", order=2), bound("classical", order=1)]
    two = {k: v[:2] for k, v in without.items()}
    p2 = FluidComponent.step_batch(mixed, 0.0, 1e-5, two)["p"]
    single = bound("classical", order=1).step(0.0, 1e-5, {k: v[1] for k, v in two.items()})["p"]
    assert p2[1].tobytes() == single.tobytes()


def test_missing_and_bad_read_fields_are_still_named():
    comp = bound("classical", order=2)
    good = kin()
    with pytest.raises(ProtocolError, match="'dwdx' is missing"):
        comp.step(0.0, 1e-5, {"dwdt": good["dwdt"]})
    nan = good["dwdx"].copy()
    nan[5] = np.nan
    with pytest.raises(NonFiniteError, match="'dwdx' is NaN or infinite at node 5"):
        comp.step(0.0, 1e-5, {"dwdx": nan, "dwdt": good["dwdt"]})


# -- a model that reads w -----------------------------------------------------------


def test_a_model_that_reads_w_gets_it_and_has_it_checked():
    model = make_model("tests.test_fluid_reads:FoundationPiston", FLOW, {"stiffness": 2.0e6})
    comp = FluidComponent(model)
    comp.initialize({"nodes": NODES})
    assert comp.reads == ("w", "dwdx", "dwdt")
    assert [f.name for f in comp.describe().reads] == ["w", "dwdx", "dwdt"]
    inputs = kin(seed=4)
    p = comp.step(0.0, 1e-5, inputs)["p"]
    # against Lighthill's first-order piston theory (c1 = 1) on the freestream
    piston = bound("classical", order=1, coefficients="lighthill")
    p_piston = piston.step(0.0, 1e-5, inputs)["p"]
    np.testing.assert_allclose(p - p_piston, 2.0e6 * inputs["w"], rtol=1e-9, atol=1e-9)
    # and its linearization at rest is first-order piston theory (w enters neither)
    L1, L2 = linear_coefficients(model, N)
    np.testing.assert_allclose(L2, FLOW.gamma * FLOW.p_inf / FLOW.a_inf, rtol=1e-7)
    np.testing.assert_allclose(L1, L2 * FLOW.U_inf, rtol=1e-7)
    with pytest.raises(ProtocolError, match="'w' is missing"):
        comp.step(0.0, 1e-5, {"dwdx": inputs["dwdx"], "dwdt": inputs["dwdt"]})
    with pytest.raises(ProtocolError, match="input shapes differ"):
        comp.step(0.0, 1e-5, {**inputs, "w": np.zeros((2, N))})
    bad = inputs["w"].copy()
    bad[11] = np.inf
    with pytest.raises(NonFiniteError, match="'w' is NaN or infinite at node 11"):
        comp.step(0.0, 1e-5, {**inputs, "w": bad})


def test_finite_differences_pass_w_none_to_a_model_that_does_not_read_it():
    comp = bound("classical", order=2)
    inputs = kin(seed=6)
    fd = finite_difference_jacobian(comp.model.pressure, None, inputs["dwdx"], inputs["dwdt"])
    exact = comp.model.jacobian(None, inputs["dwdx"], inputs["dwdt"])
    np.testing.assert_allclose(fd[0], exact[0], rtol=1e-6)
    np.testing.assert_allclose(fd[1], exact[1], rtol=1e-6)
    small = bound("classical", order=2)
    n = 6
    small.initialize({"nodes": NODES[:n]})
    full = finite_difference_jacobian(
        small.model.pressure, None, inputs["dwdx"][:n], inputs["dwdt"][:n], full=True
    )
    diag = small.model.jacobian(None, inputs["dwdx"][:n], inputs["dwdt"][:n])
    np.testing.assert_allclose(np.diag(full[1]), diag[1], rtol=1e-6)
    assert np.count_nonzero(full[1] - np.diag(np.diag(full[1]))) == 0  # a local model


# -- bad declarations -------------------------------------------------------------


@pytest.mark.parametrize(
    "reads, message",
    [
        (("dwdx", "dwdt", "q"), r"names 'q', not a field the structure provides"),
        (("w", "dwdt"), r"leaves out 'dwdx'"),
        (("dwdx",), r"leaves out 'dwdt'"),
        (("dwdx", "dwdx", "dwdt"), r"names 'dwdx' twice"),
        ("dwdx", r"must be a tuple of field names"),
    ],
)
def test_a_bad_reads_is_a_setup_error_naming_the_model_and_the_field(reads, message):
    class BadReads(FoundationPiston):
        pass

    BadReads.reads = reads
    with pytest.raises(SetupError, match=message) as err:
        FluidComponent(BadReads(FLOW))
    assert err.value.field == "fluid.model"
    assert "BadReads.reads" in str(err.value)


def test_reads_in_another_order_are_listed_in_the_canonical_one():
    class Shuffled(FoundationPiston):
        reads = ("dwdt", "w", "dwdx")

    assert declared_reads(Shuffled(FLOW)) == ("w", "dwdx", "dwdt")


def test_a_duck_typed_model_without_reads_reads_everything():
    class Duck:
        def bind(self, nodes):  # noqa: ANN001, ANN201
            return {"p_l": np.full(nodes.shape[0], 1.0e5)}

        def pressure(self, w, dwdx, dwdt, out=None):  # noqa: ANN001, ANN201
            return 1.0e5 + w + dwdx + dwdt

    assert FluidComponent(Duck()).reads == ("w", "dwdx", "dwdt")


# -- the orchestrator sends what the fluid reads -------------------------------------


def _descriptions(fluid_reads: tuple[str, ...]) -> tuple[Description, Description]:
    fluid = Description(
        name="fluid",
        reads=tuple(FieldSpec(k, (N,), "") for k in fluid_reads),
        writes=(FieldSpec("p", (N,), "Pa"),),
    )
    structure = Description(
        name="structure",
        reads=(FieldSpec("p", (N,), "Pa"),),
        writes=tuple(FieldSpec(k, (N,), "") for k in ("w", "dwdx", "dwdt", "q", "qdot")),
    )
    return fluid, structure


def test_the_structure_sends_the_fields_the_fluid_declares():
    from orchestrator.transport.distributed import fluid_reads

    assert fluid_reads(*_descriptions(("dwdx", "dwdt"))) == {"dwdx": (N,), "dwdt": (N,)}
    assert list(fluid_reads(*_descriptions(("w", "dwdx", "dwdt")))) == ["w", "dwdx", "dwdt"]
    # a fluid process (another language) that reads what the structure has not
    with pytest.raises(SetupError, match=r"'q' is not one") as err:
        fluid_reads(*_descriptions(("dwdx", "dwdt", "q")))
    assert err.value.field == "components.fluid"
    with pytest.raises(SetupError) as err:
        fluid_reads(*_descriptions(()))
    assert err.value.field == "components.fluid"
    fluid, structure = _descriptions(("w", "dwdx", "dwdt"))
    structure = Description(name="structure", reads=structure.reads, writes=structure.writes[1:])
    with pytest.raises(SetupError, match=r"does not write 'w'") as err:
        fluid_reads(fluid, structure)
    assert err.value.field == "components.structure"


# -- distributed runs (spawned processes, loopback) -----------------------------------

STEPS = 300
SPAWN = """
[components.structure]
where = "spawn"
[components.fluid]
where = "spawn"
"""


def _case(tmp_path: Path, rom_file: Path, out: str, extra: str = ""):
    from tests.transport_procs import rc19_file_case

    return rc19_file_case(tmp_path, rom_file, out, steps=STEPS, extra=extra)


def _in_process_q(case) -> bytes:
    from orchestrator.assembly import assemble

    asm = assemble(case)
    dt = case.time.dt
    return b"".join(asm.scheme.advance(k, k * dt, dt)["q"].tobytes() for k in range(STEPS))


def _distributed(case) -> tuple[bytes, list[set[str]]]:
    """The modal state of every step of a spawned run, and the field names of
    the structure's step messages it heard on the structure's key."""
    from orchestrator.assembly import fluid_setup, make_rom, structure_setup
    from orchestrator.transport import keys, wire
    from orchestrator.transport.distributed import Cluster, StreamingLooseScheme

    rom = make_rom(case)
    q, names = [], []
    with Cluster(case) as cluster:
        s, f = cluster.handles["structure"], cluster.handles["fluid"]
        static = f.initialize(fluid_setup(case, rom.nodes))
        kin0 = s.initialize(structure_setup(case, static, rom.n_modes))

        def hear(sample) -> None:  # noqa: ANN001 - a zenoh thread: never block it
            env = wire.decode(sample.payload.to_bytes(), run_id=cluster.run_id, kinds=("fields",))
            names.append(set(env.fields))

        heard = cluster.session.declare_subscriber(keys.fields(cluster.run_id, "structure"), hear)
        time.sleep(0.5)  # the subscription reaches the structure process
        scheme = StreamingLooseScheme(cluster, kin0, STEPS, 100)
        dt = case.time.dt
        for k in range(STEPS):
            q.append(scheme.advance(k, k * dt, dt)["q"].tobytes())
        heard.undeclare()
    return b"".join(q), names


@pytest.mark.timeout(120)
def test_a_piston_fluid_process_is_sent_only_dwdx_and_dwdt(tmp_path, rom_file):
    from tests.transport_procs import serve_children

    case = _case(tmp_path, rom_file, "piston", SPAWN)
    q, names = _distributed(case)
    assert len(names) >= STEPS // 2, "the structure's step messages were not heard"
    assert all(n == {"dwdx", "dwdt"} for n in names), names[:3]
    assert q == _in_process_q(_case(tmp_path, rom_file, "piston-local"))
    assert not serve_children()


@pytest.mark.timeout(120)
def test_a_fluid_process_that_reads_w_is_sent_w(tmp_path, rom_file):
    from tests.transport_procs import serve_children

    model = '[fluid]\nmodel = "tests.test_fluid_reads:FoundationPiston"\n'
    model += "options = { stiffness = 2.0e6 }\n"
    q, names = _distributed(_case(tmp_path, rom_file, "foundation", model + SPAWN))
    assert len(names) >= STEPS // 2, "the structure's step messages were not heard"
    assert all(n == {"w", "dwdx", "dwdt"} for n in names), names[:3]
    local = _in_process_q(_case(tmp_path, rom_file, "foundation-local", model))
    assert q == local
    # w matters in this run: without the foundation term it is another one
    free = model.replace("2.0e6", "0.0")
    assert local != _in_process_q(_case(tmp_path, rom_file, "free-local", free))
    assert not serve_children()
