"""TLS and mutual TLS on loopback, with throw-away CAs made by ``trustme``:
a mutual-TLS run on ``tls/127.0.0.1`` endpoints (certificates naming the IP)
gives the in-process results bit for bit; a listener with mutual TLS refuses a
peer whose certificate another CA signed; host names are verified on connect;
a component that cannot pass TLS stops the run within its timeout, named."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from orchestrator.cli import EXIT_COMPONENT, main
from orchestrator.recorder import read_results
from orchestrator.transport.distributed import run_distributed
from orchestrator.transport.session import SessionSettings, TlsSettings, open_session
from tests.test_transport_config import documented
from tests.test_transport_run import _assert_same, _case, reference  # noqa: F401
from tests.transport_procs import serve_children, start_serve, stop

trustme = pytest.importorskip("trustme")


def _pki(
    d: Path, name: str, ca: trustme.CA, *identities: str, write_ca: bool = True
) -> dict[str, Path]:
    """``ca``'s certificate (unless ``write_ca`` is false) and a certificate + key
    for ``identities``, as PEM files in ``d``."""
    d.mkdir(parents=True, exist_ok=True)
    leaf = ca.issue_cert(*identities, common_name=name)
    files = {
        "root_ca": d / "ca.pem",
        "certificate": d / f"{name}.pem",
        "private_key": d / f"{name}.key",
    }
    if write_ca:
        ca.cert_pem.write_to_path(str(files["root_ca"]))
    leaf.cert_chain_pems[0].write_to_path(str(files["certificate"]))
    leaf.private_key_pem.write_to_path(str(files["private_key"]))
    return files


def _port() -> int:
    from orchestrator.transport.session import free_tcp_port

    return free_tcp_port()


def _tls(files: dict[str, Path], **kw: bool) -> TlsSettings:
    return TlsSettings(**{k: str(v) for k, v in files.items()}, **kw)


def _links(listener: SessionSettings, connector: SessionSettings, wait_s: float) -> bool:
    """Whether ``connector`` establishes a zenoh link to ``listener`` within ``wait_s``."""
    a = open_session(listener)
    try:
        b = open_session(connector)
        try:
            deadline = time.monotonic() + wait_s
            while time.monotonic() < deadline:
                if list(a.info.peers_zid()):
                    return True
                time.sleep(0.05)
            return False
        finally:
            b.close()
    finally:
        a.close()


@pytest.mark.timeout(60)
def test_mutual_tls_run_on_ip_endpoints_equals_in_process(
    tmp_path,
    rom_file,
    reference,  # noqa: F811 - the fixture imported above
) -> None:
    _pki(tmp_path / "pki", "member", trustme.CA(), "127.0.0.1", "localhost")
    # paths relative to the case file; verify_name_on_connect stays on (the IP SAN)
    # the mutual-TLS example of docs/distributed.md, on free ports
    placement = (
        documented('where = "spawn"', "mutual = true")
        .replace("127.0.0.1:7451", f"127.0.0.1:{_port()}")
        .replace("127.0.0.1:7452", f"127.0.0.1:{_port()}")
    )
    case = _case(tmp_path, rom_file, "mtls", placement=placement)
    assert case.components.fluid.tls.root_ca == str(tmp_path / "pki" / "ca.pem")
    result = run_distributed(case)
    _assert_same(reference, read_results(result.rundir))
    assert not serve_children()


@pytest.mark.timeout(30)
def test_mutual_tls_refuses_a_certificate_of_another_ca(tmp_path) -> None:
    ca = trustme.CA()
    good = _pki(tmp_path / "good", "member", ca, "127.0.0.1")
    rogue = _pki(tmp_path / "rogue", "rogue", trustme.CA(), "127.0.0.1")
    rogue["root_ca"] = good["root_ca"]  # it trusts the run's CA, but the run does not trust it
    ep = f"tls/127.0.0.1:{_port()}"
    connector = SessionSettings(connect=(ep,), tls=_tls(rogue))
    # without mutual TLS the listener shows its certificate and asks for none: linked
    assert _links(SessionSettings(listen=(ep,), tls=_tls(good)), connector, 10.0)
    ep = f"tls/127.0.0.1:{_port()}"
    connector = SessionSettings(connect=(ep,), tls=_tls(rogue))
    assert not _links(SessionSettings(listen=(ep,), tls=_tls(good, mutual=True)), connector, 1.5)
    member = SessionSettings(connect=(ep,), tls=_tls(good, mutual=True))
    assert _links(SessionSettings(listen=(ep,), tls=_tls(good, mutual=True)), member, 10.0)


@pytest.mark.timeout(30)
def test_host_name_is_verified_on_connect(tmp_path) -> None:
    """A certificate for 'localhost' only, served on tls/127.0.0.1: refused while
    verify_name_on_connect is on, accepted with it off."""
    files = _pki(tmp_path, "member", trustme.CA(), "localhost")
    for verify, expect, wait in ((True, False, 1.5), (False, True, 10.0)):
        ep = f"tls/127.0.0.1:{_port()}"
        listener = SessionSettings(listen=(ep,), tls=_tls(files))
        connector = SessionSettings(connect=(ep,), tls=_tls(files, verify_name_on_connect=verify))
        assert _links(listener, connector, wait) is expect, verify


@pytest.mark.timeout(40)
def test_component_refused_by_mutual_tls_stops_the_run_within_its_timeout(
    tmp_path,
    rom_file,
    capsys,
) -> None:
    ca = trustme.CA()
    _pki(tmp_path / "pki", "member", ca, "127.0.0.1")
    # another CA's certificate; its root_ca file stays the run's CA
    _pki(tmp_path / "pki", "rogue", trustme.CA(), "127.0.0.1", write_ca=False)
    s_ep, f_ep = f"tls/127.0.0.1:{_port()}", f"tls/127.0.0.1:{_port()}"

    def table(cert: str) -> str:
        return (
            f'tls = {{ root_ca = "pki/ca.pem", certificate = "pki/{cert}.pem", '
            f'private_key = "pki/{cert}.key", mutual = true }}\ntimeout_s = 3.0\n'
        )

    text = (
        '[transport]\nrun_id = "refused"\n'
        f'[components.structure]\nwhere = "remote"\nendpoints = ["{s_ep}"]\n{table("member")}'
        f'[components.fluid]\nwhere = "remote"\nendpoints = ["{f_ep}"]\n{table("member")}'
    )
    case = _case(tmp_path, rom_file, "refused", placement=text)
    good_file, rogue_file = tmp_path / "good.toml", tmp_path / "rogue.toml"
    good_file.write_text(case.source_text)
    rogue_file.write_text(case.source_text.replace("pki/member.", "pki/rogue."))
    procs = [
        start_serve("structure", good_file, "refused", s_ep, [f_ep], tmp_path / "s.log"),
        start_serve("fluid", rogue_file, "refused", f_ep, [s_ep], tmp_path / "f.log"),
    ]
    try:
        for log in ("s.log", "f.log"):  # both processes up (each opened its session)
            deadline = time.monotonic() + 20
            while "ready" not in (tmp_path / log).read_text() and time.monotonic() < deadline:
                time.sleep(0.05)
        t0 = time.monotonic()
        code = main(["run", str(good_file), "--no-progress", "--no-plots"])
        elapsed = time.monotonic() - t0
    finally:
        for p in procs:
            stop(p)
    err = capsys.readouterr().err
    assert code == EXIT_COMPONENT, err
    assert "'fluid' (remote, expected on " + f_ep in err
    assert "did not join run 'refused' within 3 s" in err and "'structure'" not in err
    assert "it is not reachable: check that its certificate is signed by the root_ca" in err
    assert 2.5 < elapsed < 10.0
    assert not (tmp_path / "refused").exists()  # nothing written
