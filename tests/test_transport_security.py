"""TLS links and zenoh access control on loopback: a spawned run over TLS with
an access-control list that allows only the run's keys gives the in-process
results bit for bit; bad TLS or ACL settings are setup errors naming them."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest

from components.errors import SetupError
from orchestrator.recorder import read_results
from orchestrator.transport.distributed import run_distributed
from orchestrator.transport.session import (
    SessionSettings,
    TlsSettings,
    build_config,
    open_session,
)
from tests.test_transport_run import _assert_same, _case, reference  # noqa: F401
from tests.transport_procs import endpoint, serve_children

ACL = """{
  enabled: true,
  default_permission: "deny",
  rules: [
    {
      id: "this run only",
      permission: "allow",
      flows: ["ingress", "egress"],
      messages: ["put", "delete", "declare_subscriber", "query", "declare_queryable",
                 "reply", "liveliness_token", "declare_liveliness_subscriber",
                 "liveliness_query"],
      key_exprs: ["panelcosim/secure-run/**"],
    },
  ],
  subjects: [{ id: "loopback", interfaces: ["lo"] }],
  policies: [{ rules: ["this run only"], subjects: ["loopback"] }],
}
"""


def _certificates(d: Path) -> dict[str, Path]:
    """A throw-away CA and a certificate for localhost / 127.0.0.1."""

    def ssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True)

    ssl(
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=panel-cosim test CA",
    )
    ssl(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "key.pem",
        "-out",
        "req.csr",
        "-subj",
        "/CN=localhost",
    )
    (d / "ext.cnf").write_text(
        "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
        "keyUsage=digitalSignature,keyEncipherment\nextendedKeyUsage=serverAuth,clientAuth\n"
    )
    ssl(
        "x509",
        "-req",
        "-in",
        "req.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "cert.pem",
        "-days",
        "2",
        "-extfile",
        "ext.cnf",
    )
    return {"root_ca": d / "ca.pem", "certificate": d / "cert.pem", "private_key": d / "key.pem"}


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
@pytest.mark.timeout(120)
def test_spawned_run_over_tls_with_access_control_equals_in_process(
    tmp_path,
    rom_file,
    reference,  # noqa: F811 - the fixture imported above
) -> None:
    c = _certificates(tmp_path)
    (tmp_path / "acl.json5").write_text(ACL)
    table = (
        f'tls = {{ root_ca = "{c["root_ca"]}", certificate = "{c["certificate"]}", '
        f'private_key = "{c["private_key"]}" }}\naccess_control = "acl.json5"\n'
    )
    placement = (
        '[transport]\nrun_id = "secure-run"\n'
        f'[components.structure]\nwhere = "spawn"\n{table}'
        f'[components.fluid]\nwhere = "spawn"\n{table}'
    )
    result = run_distributed(_case(tmp_path, rom_file, "secure", placement=placement))
    _assert_same(reference, read_results(result.rundir))
    assert not serve_children()


@pytest.mark.timeout(30)
def test_access_control_blocks_keys_outside_the_run(tmp_path) -> None:
    (tmp_path / "acl.json5").write_text(ACL)
    acl = str(tmp_path / "acl.json5")
    a_ep, b_ep = endpoint(), endpoint()
    a = open_session(SessionSettings(listen=(a_ep,), access_control=acl))
    b = open_session(SessionSettings(listen=(b_ep,), connect=(a_ep,), access_control=acl))
    try:
        allowed = a.declare_subscriber("panelcosim/secure-run/fields/structure")
        denied = a.declare_subscriber("panelcosim/other-run/fields/structure")
        deadline = time.monotonic() + 10
        got = None
        while got is None and time.monotonic() < deadline:
            b.put("panelcosim/secure-run/fields/structure", b"ok")
            b.put("panelcosim/other-run/fields/structure", b"no")
            time.sleep(0.1)
            got = allowed.try_recv()
        assert got is not None and got.payload.to_bytes() == b"ok"
        time.sleep(0.3)
        assert denied.try_recv() is None
    finally:
        a.close()
        b.close()


def test_bad_tls_and_acl_settings_are_setup_errors(tmp_path) -> None:
    with pytest.raises(SetupError, match=r"tls.root_ca: file '.*missing.pem' not found"):
        build_config(SessionSettings(tls=TlsSettings(root_ca=str(tmp_path / "missing.pem"))))
    (tmp_path / "ca.pem").write_text("x")
    with pytest.raises(SetupError, match="certificate and private_key go together"):
        build_config(
            SessionSettings(
                tls=TlsSettings(
                    root_ca=str(tmp_path / "ca.pem"), certificate=str(tmp_path / "ca.pem")
                )
            )
        )
    (tmp_path / "acl.json5").write_text("{ enabled: true, rules: 42 }")
    with pytest.raises(SetupError, match="access_control: zenoh rejected the ACL file"):
        build_config(SessionSettings(access_control=str(tmp_path / "acl.json5")))
    with pytest.raises(SetupError, match="access_control: file"):
        build_config(SessionSettings(access_control=str(tmp_path / "none.json5")))
    with pytest.raises(SetupError, match="transport.mode"):
        build_config(SessionSettings(mode="bogus"))
