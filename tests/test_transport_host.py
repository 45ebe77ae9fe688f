"""A component process rejects malformed messages, reports each one naming what
did not match, and keeps serving: the next valid message gets its answer, bit
for bit the in-process component's."""

from __future__ import annotations

import time

import msgpack
import numpy as np
import pytest

from components.errors import ProtocolError, SimulationError
from orchestrator.assembly import make_component, make_panel
from orchestrator.case import load_case
from orchestrator.transport import keys, wire
from orchestrator.transport.host import FOLLOWER, Schedule
from orchestrator.transport.remote import Liveliness, RemoteComponent
from orchestrator.transport.session import open_session, peer_settings
from tests.transport_procs import RC19, endpoint, start_serve, stop

RUN = "host-test"
DT = 1e-5


@pytest.mark.timeout(60)
def test_fluid_process_rejects_malformed_messages_and_keeps_serving(tmp_path) -> None:
    case = load_case(RC19)
    nodes = make_panel(case).nodes()
    n = nodes.shape[0]
    me, fluid_ep = endpoint(), endpoint()
    session = open_session(peer_settings([me], []))
    proc = start_serve("fluid", RC19, RUN, fluid_ep, [me], tmp_path / "fluid.log")
    try:
        live = Liveliness(session, RUN)
        token_o = session.liveliness().declare_token(keys.alive(RUN, keys.ORCHESTRATOR))
        token_s = session.liveliness().declare_token(keys.alive(RUN, "structure"))
        outputs = session.declare_subscriber(keys.fields(RUN, "fluid"))
        reports = session.declare_subscriber(keys.report(RUN, "fluid"))
        pub = session.declare_publisher(keys.fields(RUN, "structure"))
        assert not live.wait_for(("fluid",), 30.0), (tmp_path / "fluid.log").read_text()
        fluid = RemoteComponent(session, RUN, "fluid", live, timeout_s=30.0)
        static = fluid.initialize({"nodes": nodes})
        local = make_component(case, "fluid")
        local_static = local.initialize({"nodes": nodes})
        assert static["p_l"].tobytes() == local_static["p_l"].tobytes()

        reads = {k: (n,) for k in ("w", "dwdx", "dwdt")}
        fluid.run(Schedule(0, 2, DT, FOLLOWER, reads).to_wire())
        rng = np.random.default_rng(3)
        kin = {k: 1e-4 * rng.standard_normal(n) for k in reads}
        good = wire.encode(RUN, "fields", "structure", 0, 0.0, fields=kin)
        raw = msgpack.unpackb(good)
        bad = {
            "truncated": (good[: len(good) // 3], "not valid msgpack"),
            "shape": (
                wire.encode(RUN, "fields", "structure", 0, 0.0, fields={**kin, "w": kin["w"][:-1]}),
                r"field 'w' .*shape \(860,\) != \(861,\)",
            ),
            "run id": (
                msgpack.packb({**raw, "run": "another-run"}),
                r"run id 'another-run' != 'host-test'",
            ),
            "version": (msgpack.packb({**raw, "v": 99}), r"schema version 99 != 1"),
            "step": (
                wire.encode(RUN, "fields", "structure", 7, 7 * DT, fields=kin),
                r"step 7 from 'structure' != 0",
            ),
        }
        for what, (payload, pattern) in bad.items():
            pub.put(payload)
            sample = reports.handler.recv()
            env = wire.decode(sample.payload.to_bytes(), run_id=RUN, kinds=("report",))
            assert env.body["type"] == "ProtocolError", what
            with pytest.raises(ProtocolError, match=pattern):
                raise ProtocolError(env.body["message"])
            assert proc.poll() is None, f"the fluid process died on a bad {what}"
        assert outputs.try_recv() is None  # nothing answered a rejected message

        for k in range(2):
            kin_k = {f: a * (k + 1) for f, a in kin.items()}
            pub.put(wire.encode(RUN, "fields", "structure", k, k * DT, fields=kin_k))
            env = wire.decode(outputs.recv().payload.to_bytes(), run_id=RUN, kinds=("fields",))
            assert env.step == k and env.sender == "fluid"
            expected = local.step(k * DT, DT, kin_k)["p"]
            assert env.fields["p"].tobytes() == expected.tobytes()
        # terminate also ends a running schedule: answered at once, not after
        # the 1000 steps that never come
        fluid.run(Schedule(2, 1000, DT, FOLLOWER, reads).to_wire())
        pub.put(wire.encode(RUN, "fields", "structure", 2, 2 * DT, fields=kin))
        env = wire.decode(outputs.recv().payload.to_bytes(), run_id=RUN, kinds=("fields",))
        assert env.step == 2
        t0 = time.monotonic()
        assert fluid.call("terminate", timeout=10.0) is None
        assert time.monotonic() - t0 < 5.0
        assert proc.wait(10) == 0
        del token_o, token_s
    finally:
        stop(proc)
        session.close()
        time.sleep(0)


class _Doubler:
    """A component whose output ``y`` is twice its input ``x``; a NaN input fails."""

    def step(self, t, dt, inputs):
        if not np.all(np.isfinite(inputs["x"])):
            raise SimulationError("input 'x' is NaN", component="doubler")
        return {"y": 2.0 * inputs["x"]}


def test_a_failed_grouped_schedule_keeps_the_last_outputs_and_publishes_nothing() -> None:
    """Group 1 of 2 fails at the first step: ``outputs`` still answers the
    ensemble's outputs at k0 (not None, which reads as 'run before
    initialize'), the error names the ensemble member, and nothing counts as
    published so the next schedule publishes again."""
    from types import SimpleNamespace

    from orchestrator.transport.ensemble import Ensemble
    from orchestrator.transport.host import LEADER, ComponentHost

    groups = (2, 2)
    x = np.ones((4, 1))
    x[3] = np.nan
    messages = []
    for g, (a, b) in enumerate(((0, 2), (2, 4))):
        writer = wire.StepWriter(RUN, "fluid", {"x": (2, 1)}, g)
        messages.append(bytes(writer.write(0, 0.0, {"x": x[a:b]})))
    feed = iter(messages)
    outputs = {"y": np.zeros((4, 1))}
    host = SimpleNamespace(
        component=Ensemble([_Doubler() for _ in range(4)]),
        run_id=RUN,
        upstream="fluid",
        _data=SimpleNamespace(
            recv=lambda: SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: next(feed)))
        ),
        _publish=lambda *args, **kwargs: None,
        _used_outputs=lambda s: None,  # every output (no selection)
        _published=(0, groups),
        _last_outputs=outputs,
        _step_now=0,
    )
    s = Schedule(k0=0, n_steps=3, dt=DT, role=LEADER, reads={"x": (4, 1)}, groups=groups)
    with pytest.raises(SimulationError, match="ensemble member 3: "):
        ComponentHost._steps_grouped(host, s, None)
    assert host._last_outputs is outputs and host._published is None


@pytest.mark.timeout(30)
def test_a_call_nobody_answers_fails_naming_the_call_and_the_wait() -> None:
    """A live component that never replies: the call ends after its timeout
    with ComponentDiedError, whether zenoh's own query timeout (an error reply
    ``Timeout``, not a protocol message) or the caller's deadline comes first."""
    from components.errors import ComponentDiedError

    session = open_session(peer_settings([endpoint()], []))
    held = []  # the queries, never answered
    try:
        queryable = session.declare_queryable(keys.rpc(RUN, "mute"), held.append)
        token = session.liveliness().declare_token(keys.alive(RUN, "mute"))
        live = Liveliness(session, RUN)
        assert not live.wait_for(("mute",), 10.0)
        mute = RemoteComponent(session, RUN, "mute", live, timeout_s=0.3)
        for _ in range(5):
            t0 = time.monotonic()
            with pytest.raises(
                ComponentDiedError, match=r"'mute'.*no reply to 'describe' within 0\.3 s"
            ):
                mute.call("describe")
            assert time.monotonic() - t0 < 5.0
        assert len(held) == 5
        del queryable, token
    finally:
        held.clear()
        session.close()
