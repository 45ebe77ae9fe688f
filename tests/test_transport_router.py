"""A run through ``panel-cosim router`` on loopback: the components and the
orchestrator listen nowhere and connect only to the router (zenoh clients of
it), so every message goes through the router; the results are the in-process
run's bit for bit, and the router stops cleanly on SIGTERM."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from components.errors import ComponentDiedError, SetupError
from orchestrator.case import parse_case
from orchestrator.recorder import read_results
from orchestrator.transport.distributed import component_settings, run_distributed
from orchestrator.transport.router import router_settings, router_settings_of_case
from orchestrator.transport.session import build_config, effective_mode
from tests.test_transport_config import documented
from tests.test_transport_run import (  # noqa: F401 - fixtures
    _assert_same,
    _case,
    _run_in_thread,
    reference,
)
from tests.transport_procs import ROOT, endpoint, stop

CLI = [sys.executable, "-m", "orchestrator.cli"]


def _router_only(router: str) -> str:
    """The router example of docs/distributed.md, with the router on loopback."""
    return (
        documented('router = "tcp/router.example.org:7447"')
        .replace("tcp/router.example.org:7447", router)
        .replace("timeout_s = 120.0", "timeout_s = 30.0")
    )


def _start(cmd: list[str], log: Path) -> subprocess.Popen:
    with open(log, "ab") as out:
        return subprocess.Popen(
            cmd, cwd=ROOT, stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL
        )


def _wait_for_line(log: Path, text: str, proc: subprocess.Popen, timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in log.read_text(errors="replace"):
            return
        assert proc.poll() is None, log.read_text(errors="replace")
        time.sleep(0.05)
    raise AssertionError(f"no {text!r} in {log}: {log.read_text(errors='replace')}")


def test_router_only_components_cannot_reach_each_other_directly(tmp_path) -> None:
    """The session configs of a router-only case: clients, listening nowhere,
    connecting to the router alone, multicast scouting off."""
    router = endpoint()
    case = parse_case(_router_only(router), tmp_path)
    for name in ("structure", "fluid"):
        settings = component_settings(case, name)
        assert effective_mode(settings) == "client"
        config = build_config(settings)
        assert json.loads(config.get_json("mode")) == "client"
        assert json.loads(config.get_json("listen/endpoints")) == []
        assert json.loads(config.get_json("connect/endpoints")) == [router]
        assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    r = router_settings_of_case(case)
    assert r.mode == "router" and r.listen == (router,)
    assert json.loads(build_config(r).get_json("listen/endpoints")) == [router]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("protocol", ["tcp", "tls"])
def test_run_through_the_router_equals_in_process(
    tmp_path,
    rom_file,
    reference,  # noqa: F811 - the fixture imported above
    protocol,
) -> None:
    router = endpoint()
    placement = _router_only(router)
    extra: list[str] = []
    if protocol == "tls":  # mutual TLS; the router has a certificate of its own
        trustme = pytest.importorskip("trustme")
        ca = trustme.CA()
        ca.cert_pem.write_to_path(str(tmp_path / "ca.pem"))
        for name in ("member", "router"):
            leaf = ca.issue_cert("127.0.0.1", common_name=name)
            leaf.cert_chain_pems[0].write_to_path(str(tmp_path / f"{name}.pem"))
            leaf.private_key_pem.write_to_path(str(tmp_path / f"{name}.key"))
        extra = ["--certificate", str(tmp_path / "router.pem")]
        extra += ["--private-key", str(tmp_path / "router.key")]
        router = router.replace("tcp/", "tls/")
        tls = (
            'tls = { root_ca = "ca.pem", certificate = "member.pem", '
            'private_key = "member.key", mutual = true }\n'
        )
        placement = placement.replace("tcp/", "tls/").replace(
            "timeout_s = 30.0\n", f"timeout_s = 30.0\n{tls}"
        )
    case = _case(tmp_path, rom_file, "routed", placement=placement)
    assert case.components.fluid.router == router
    case_file = tmp_path / "routed.toml"
    case_file.write_text(case.source_text)
    procs = _start_routed(tmp_path, case_file, router, *extra)
    r = procs[0]
    try:
        result = run_distributed(case)
        _assert_same(reference, read_results(result.rundir))
        for p in procs[1:]:
            assert p.wait(15) == 0  # served one run and left cleanly
        assert r.poll() is None  # the router outlives runs
        r.send_signal(signal.SIGTERM)
        assert r.wait(10) == 0
    finally:
        for p in procs:
            stop(p)


def _start_routed(
    tmp_path: Path, case_file: Path, router: str, *extra: str
) -> list[subprocess.Popen]:
    """The router (from the case), then both components (clients of it)."""
    r = _start([*CLI, "router", "--case", str(case_file), *extra], tmp_path / "router.log")
    _wait_for_line(tmp_path / "router.log", f"listening on {router}", r)
    return [r] + [
        _start(
            [sys.executable, "-m", f"components.{n}", str(case_file), "--wait", "60"],
            tmp_path / f"{n}.log",
        )
        for n in ("structure", "fluid")
    ]


@pytest.mark.timeout(60)
@pytest.mark.parametrize(
    ("victim", "sig"),
    [("fluid", signal.SIGKILL), ("fluid", signal.SIGSTOP), ("router", signal.SIGKILL)],
    ids=["kill-fluid", "stop-fluid", "kill-router"],
)
def test_dead_or_hung_component_or_router_stops_the_run(
    tmp_path,
    rom_file,
    victim,
    sig,
) -> None:
    """The fluid's link is to the router only: its death (or its silence past the
    1 s lease) still reaches the orchestrator through the router, within seconds.
    A dead router cuts every link: the run stops naming a component, which exits."""
    router = endpoint()
    case = _case(tmp_path, rom_file, "routed-fault", steps=200_000, placement=_router_only(router))
    case_file = tmp_path / "routed.toml"
    case_file.write_text(case.source_text)
    results = tmp_path / "routed-fault" / "results.h5"
    procs = _start_routed(tmp_path, case_file, router)
    thread = None
    try:
        thread, box = _run_in_thread(case)
        deadline = time.monotonic() + 30
        while not results.exists() and time.monotonic() < deadline and thread.is_alive():
            time.sleep(0.02)
        time.sleep(0.5)  # well into the steps
        assert thread.is_alive(), box
        procs[{"router": 0, "structure": 1, "fluid": 2}[victim]].send_signal(sig)
        hit = time.monotonic()
        thread.join(20)
        assert not thread.is_alive()
        err = box.get("error")
        assert isinstance(err, ComponentDiedError), box
        assert err.component == victim or victim == "router", err
        assert err.step is not None and err.step > 0
        assert box["at"] - hit <= 5.0
        got = read_results(results.parent)
        assert got.attrs["status"] == "failed" and got.rows - 1 == err.step
        assert procs[1].wait(15) is not None  # the structure process ended with the run
        if victim == "router":
            assert procs[2].wait(15) is not None
        else:
            assert procs[0].poll() is None  # the router serves on
    finally:
        for p in procs:
            stop(p)
        if thread is not None:
            thread.join(10)


@pytest.mark.timeout(30)
def test_router_command_errors(tmp_path) -> None:
    case_file = tmp_path / "no_router.toml"
    case_file.write_text('[components.structure]\nwhere = "spawn"\n')
    out = subprocess.run(
        [*CLI, "router", "--case", str(case_file)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert out.returncode == 2, out.stderr
    assert "components.structure.router: the case names no router" in out.stderr
    with socket.socket() as busy:  # a port already taken
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        for args, words in (
            (["--listen", f"tcp/127.0.0.1:{port}"], "cannot open a zenoh session"),
            (["--lease", "0"], "--lease: must be > 0"),
            (["--certificate", "c.pem"], "--certificate: --certificate and --private-key go"),
        ):
            out = subprocess.run(
                [*CLI, "router", *args], cwd=ROOT, capture_output=True, text=True, timeout=20
            )
            assert out.returncode == 2 and words in out.stderr, out.stderr
            assert "Traceback" not in out.stderr
    with pytest.raises(SetupError, match="at least one endpoint"):
        router_settings(())


def test_router_of_a_case_refuses_two_access_control_files_and_names_its_certificate() -> None:
    """The router enforces one ACL: components naming different files are a
    setup error naming the field; the same file (or one of them alone) is the
    router's. Its certificate is that of the first component with a tls table."""
    from types import SimpleNamespace

    from orchestrator.transport.router import router_tls_component

    def placement(acl=None, tls=None):
        return SimpleNamespace(
            router="tls/127.0.0.1:7447", tls=tls, access_control=acl, lease_s=1.0
        )

    def case(structure, fluid):
        return SimpleNamespace(components=SimpleNamespace(structure=structure, fluid=fluid))

    with pytest.raises(SetupError, match=r"components\.fluid\.access_control: '/b\.json' differs"):
        router_settings_of_case(case(placement("/a.json"), placement("/b.json")))
    same = router_settings_of_case(case(placement("/a.json"), placement("/a.json")))
    assert same.access_control == "/a.json"
    assert router_settings_of_case(case(placement(), placement("/b.json"))).access_control == (
        "/b.json"
    )
    tls = SimpleNamespace(
        root_ca="/ca.pem",
        certificate="/fluid.pem",
        private_key="/fluid.key",
        mutual=True,
        verify_name_on_connect=True,
    )
    both = case(placement(), placement(tls=tls))
    assert router_tls_component(both) == "fluid"
    assert router_settings_of_case(both).tls.certificate == "/fluid.pem"
    assert router_tls_component(case(placement(), placement())) is None
