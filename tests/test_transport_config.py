"""Transport settings of a case are checked when the case is read: endpoint
syntax, colliding listen endpoints, TLS against the endpoints' protocol,
certificate and ACL files, transport keys on an in-process component, and
timeouts. Each mistake is a SetupError naming the key; the CLI exits with
code 2 and writes nothing."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from components.errors import SetupError
from orchestrator.case import parse_case
from orchestrator.cli import EXIT_SETUP, main
from orchestrator.transport.session import SessionSettings, TlsSettings, build_config

TLS = 'tls = { root_ca = "ca.pem", certificate = "c.pem", private_key = "k.pem" }\n'


def _two(structure: str, fluid: str = 'endpoints = ["tcp/127.0.0.1:7452"]\n') -> str:
    return (
        f'[components.structure]\nwhere = "remote"\n{structure}'
        f'[components.fluid]\nwhere = "remote"\n{fluid}'
    )


@pytest.fixture
def pki(tmp_path):
    """Files the TLS tables name (their contents are checked by zenoh, later)."""
    for name in ("ca.pem", "c.pem", "k.pem", "acl.json5"):
        (tmp_path / name).write_text("x")
    return tmp_path


BAD = [
    # endpoint syntax
    (
        'endpoints = ["127.0.0.1:7451"]\n',
        "components.structure.endpoints",
        "<protocol>/<host>:<port>",
    ),
    ('endpoints = ["udp/127.0.0.1:7451"]\n', "components.structure.endpoints", "tcp or tls"),
    ('endpoints = ["tcp/127.0.0.1"]\n', "components.structure.endpoints", "no <host>:<port>"),
    ('endpoints = ["tcp/:7451"]\n', "components.structure.endpoints", "no <host>:<port>"),
    ('endpoints = ["tcp/127.0.0.1:99999"]\n', "components.structure.endpoints", "1-65535"),
    ('endpoints = ["tcp/127.0.0.1:http"]\n', "components.structure.endpoints", "1-65535"),
    ('endpoints = ["tcp/::1:7451"]\n', "components.structure.endpoints", "in brackets"),
    (
        'endpoints = ["tcp/127.0.0.1:7451"]\nconnect = ["tcp/h"]\n',
        "components.structure.connect",
        "no <host>:<port>",
    ),
    (
        'endpoints = ["tcp/127.0.0.1:7451"]\nrouter = "tcp/router"\n',
        "components.structure.router",
        "no <host>:<port>",
    ),
    ('endpoints = "tcp/127.0.0.1:7451"\n', "components.structure.endpoints", "valid tuple"),
    # collisions
    (
        'endpoints = ["tcp/127.0.0.1:7451", "tcp/127.0.0.1:7451"]\n',
        "components.structure.endpoints",
        "twice",
    ),
    ('endpoints = ["tcp/127.0.0.1:7452"]\n', "components.fluid.endpoints", "collides"),
    ('endpoints = ["tcp/localhost:7452"]\n', "components.fluid.endpoints", "collides"),
    ('endpoints = ["tcp/0.0.0.0:7452"]\n', "components.fluid.endpoints", "collides"),
    (
        'endpoints = ["tcp/127.0.0.1:7451"]\nrouter = "tcp/127.0.0.1:7451"\n',
        "components.structure.router",
        "own listen endpoints",
    ),
    (
        'endpoints = ["tcp/127.0.0.1:7451"]\nrouter = "tcp/127.0.0.1:7452"\n',
        "components.structure.router",
        "the fluid's own listen endpoint",
    ),
    ('router = "tcp/127.0.0.1:7447"\n', "components.fluid.router", "must connect to that router"),
    # TLS against the protocol, files, pairs
    ('endpoints = ["tls/127.0.0.1:7451"]\n', "components.structure.endpoints", "no tls table"),
    (
        'endpoints = ["tcp/127.0.0.1:7451"]\nrouter = "tls/r:7447"\n',
        "components.structure.router",
        "no tls table",
    ),
    (
        f'endpoints = ["tcp/127.0.0.1:7451"]\n{TLS}',
        "components.structure.endpoints",
        "write it as tls/127.0.0.1:7451",
    ),
    (
        'endpoints = ["tls/127.0.0.1:7451"]\ntls = { root_ca = "ca.pem", certificate = "c.pem" }\n',
        "components.structure.tls.private_key",
        "go together",
    ),
    (
        'endpoints = ["tls/127.0.0.1:7451"]\ntls = { root_ca = "ca.pem", mutual = true }\n',
        "components.structure.tls.mutual",
        "needs certificate and private_key",
    ),
    (
        'endpoints = ["tls/127.0.0.1:7451"]\ntls = { root_ca = "ca.pem", mutual = "yes" }\n',
        "components.structure.tls.mutual",
        "valid boolean",
    ),
    (
        'endpoints = ["tls/127.0.0.1:7451"]\ntls = { root_ca = "ca.pem", verify = false }\n',
        "components.structure.tls.verify",
        "allowed keys: root_ca, certificate, private_key, mutual, verify_name_on_connect",
    ),
    (f'endpoints = ["tls/127.0.0.1:7451"]\n{TLS}', "components.fluid.tls", "is required"),
    # ACL file, timeouts
    (
        'endpoints = ["tcp/127.0.0.1:7451"]\ntimeout_s = 0.0\n',
        "components.structure.timeout_s",
        "greater than 0",
    ),
    (
        'endpoints = ["tcp/127.0.0.1:7451"]\ntimeout_s = -1.0\n',
        "components.structure.timeout_s",
        "greater than 0",
    ),
    (
        'endpoints = ["tcp/127.0.0.1:7451"]\ntimeout_s = nan\n',
        "components.structure.timeout_s",
        "finite number",
    ),
    (
        'endpoints = ["tcp/127.0.0.1:7451"]\nlease_s = 0.0\n',
        "components.structure.lease_s",
        "greater than 0",
    ),
    (
        'endpoints = ["tcp/127.0.0.1:7451"]\nlease_s = inf\n',
        "components.structure.lease_s",
        "finite number",
    ),
]


@pytest.mark.parametrize("structure, field, words", BAD)
def test_bad_transport_settings_name_the_key(pki, structure, field, words) -> None:
    with pytest.raises(SetupError) as info:
        parse_case(_two(structure), pki)
    assert info.value.field == field, info.value
    assert words in info.value.message, info.value


MISSING_FILES = [
    ('tls = { root_ca = "none.pem" }\n', "tls.root_ca"),
    (
        'tls = { root_ca = "ca.pem", certificate = "none.pem", private_key = "k.pem" }\n',
        "tls.certificate",
    ),
    ('access_control = "none.json5"\n', "access_control"),
]


def _spawned(structure: str) -> str:
    fluid = TLS if "tls" in structure else ""
    return (
        f'[components.structure]\nwhere = "spawn"\n{structure}'
        f'[components.fluid]\nwhere = "spawn"\n{fluid}'
    )


@pytest.mark.parametrize("structure, key", MISSING_FILES)
def test_missing_files_of_a_spawned_component(pki, structure, key) -> None:
    """This host starts a spawned component: its files must be here when the case is read."""
    with pytest.raises(SetupError) as info:
        parse_case(_spawned(structure), pki)
    assert info.value.field == f"components.structure.{key}", info.value
    assert "file not found" in info.value.message, info.value


@pytest.mark.parametrize("structure, key", MISSING_FILES)
def test_missing_files_of_a_remote_component_are_its_hosts_business(pki, structure, key) -> None:
    """A remote component's key lives on its own host: the case reads anywhere (the
    other hosts of a multi-host run do not hold it), and the process that opens a
    session with it names the missing file."""
    proto = "tls" if "tls" in structure else "tcp"
    fluid = f'endpoints = ["{proto}/127.0.0.1:7452"]\n' + (TLS if proto == "tls" else "")
    case = parse_case(_two(f'endpoints = ["{proto}/127.0.0.1:7451"]\n{structure}', fluid), pki)
    placement = case.components.structure
    settings = SessionSettings(
        tls=None
        if placement.tls is None
        else TlsSettings(
            root_ca=placement.tls.root_ca,
            certificate=placement.tls.certificate,
            private_key=placement.tls.private_key,
        ),
        access_control=placement.access_control,
    )
    with pytest.raises(SetupError) as info:
        build_config(settings)
    assert info.value.field == key, info.value
    assert "not found" in info.value.message, info.value


@pytest.mark.parametrize(
    "where, key, value",
    [
        ("local", "router", '"tcp/127.0.0.1:7447"'),
        ("local", "endpoints", '["tcp/127.0.0.1:7451"]'),
        ("local", "connect", '["tcp/127.0.0.1:7451"]'),
        ("local", "access_control", '"acl.json5"'),
        ("local", "tls", '{ root_ca = "ca.pem" }'),
    ],
)
def test_transport_keys_need_a_component_process(pki, where, key, value) -> None:
    with pytest.raises(SetupError) as info:
        parse_case(f'[components.fluid]\nwhere = "{where}"\n{key} = {value}\n', pki)
    assert info.value.field == f"components.fluid.{key}"
    assert "needs where = 'spawn' or 'remote'" in info.value.message


def test_valid_transport_settings(pki) -> None:
    # the same port on two hosts, a router elsewhere, TLS on both with relative paths
    tls = TLS.replace("}", ", mutual = true, verify_name_on_connect = false }")
    case = parse_case(
        _two(
            f'endpoints = ["tls/10.0.0.2:7451"]\nrouter = "tls/10.0.0.9:7447"\n{tls}',
            f'endpoints = ["tls/10.0.0.3:7451?so_rcvbuf=65536"]\n{tls}',
        ),
        pki,
    )
    t = case.components.fluid.tls
    assert t.root_ca == str(pki / "ca.pem") and t.mutual and not t.verify_name_on_connect
    # router only (no endpoints of its own), IPv6 in brackets, and spawn with no endpoints
    parse_case(_two('router = "tcp/[::1]:7447"\n', 'router = "tcp/[::1]:7447"\n'), pki)
    parse_case('[components.structure]\nwhere = "spawn"\n[components.fluid]\nwhere = "spawn"\n')


def test_cli_exits_2_and_writes_nothing(pki, capsys) -> None:
    out = pki / "out"
    for structure in (
        'endpoints = ["tcp/127.0.0.1:7452"]\n',
        'endpoints = ["tls/127.0.0.1:7451"]\n',
        'endpoints = ["tcp/127.0.0.1:7451"]\nlease_s = 0.0\n',
    ):
        case_file = pki / "bad.toml"
        case_file.write_text(f'[output]\ndirectory = "{out}"\n' + _two(structure))
        for argv in (["run", str(case_file)], ["serve", "structure", str(case_file)]):
            assert main(argv) == EXIT_SETUP
            err = capsys.readouterr().err
            assert "error: components." in err and "Traceback" not in err
        assert not out.exists()


DOCS = Path(__file__).resolve().parents[1] / "docs" / "distributed.md"


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", DOCS.read_text(), flags=re.S)


def test_documented_configs_validate(tmp_path) -> None:
    """Every TOML example of docs/distributed.md is a valid case (with the files it names)."""
    blocks = _blocks("toml")
    assert len(blocks) >= 7
    for block in blocks:
        for rel in re.findall(r'"(pki/[^"]+|acl\.json5)"', block):
            (tmp_path / rel).parent.mkdir(exist_ok=True)
            (tmp_path / rel).write_text("x")
        parse_case(block, tmp_path)


def test_documented_acls_are_the_tested_ones(tmp_path) -> None:
    """The ACLs of docs/distributed.md are those the tests run (up to the run id)."""
    from tests.test_transport_acl import ACL as BY_CERTIFICATE
    from tests.test_transport_acl import RUN_ID
    from tests.test_transport_security import ACL as BY_INTERFACE

    by_interface, by_certificate = _blocks("json5")
    assert by_interface.replace("rc19-cluster", "secure-run") == BY_INTERFACE
    assert by_certificate.replace("rc19-cluster", RUN_ID) == BY_CERTIFICATE
    for block in (by_interface, by_certificate):
        (tmp_path / "acl.json5").write_text(block)
        build_config(SessionSettings(access_control=str(tmp_path / "acl.json5")))


def documented(*words: str) -> str:
    """The one TOML example of docs/distributed.md containing all ``words``
    (the transport tests run those examples, on loopback)."""
    found = [b for b in _blocks("toml") if all(w in b for w in words)]
    assert len(found) == 1, (words, len(found))
    return found[0]


# -- [transport] poll_us and low_latency ------------------------------------------

SPAWN = '[components.structure]\nwhere = "spawn"\n[components.fluid]\nwhere = "spawn"\n'


@pytest.mark.parametrize(
    "text, field, words",
    [
        ("poll_us = -1.0", "transport.poll_us", "greater than or equal to 0"),
        ("poll_us = inf", "transport.poll_us", "finite number"),
        ('low_latency = "sometimes"', "transport.low_latency", "auto"),
    ],
)
def test_bad_transport_section_names_the_key(text, field, words) -> None:
    with pytest.raises(SetupError) as info:
        parse_case(f"{SPAWN}[transport]\n{text}\n")
    assert info.value.field.startswith(field), info.value
    assert words in str(info.value), info.value


@pytest.mark.parametrize("where", ["local", "remote"])
def test_forced_low_latency_needs_spawned_components(where) -> None:
    eps = 'endpoints = ["tcp/127.0.0.1:7452"]\n' if where == "remote" else ""
    text = (
        f'[components.structure]\nwhere = "spawn"\n[components.fluid]\nwhere = "{where}"\n{eps}'
        "[transport]\nlow_latency = true\n"
    )
    with pytest.raises(SetupError) as info:
        parse_case(text)
    assert info.value.field == "transport.low_latency"
    assert "where = 'spawn'" in info.value.message and "fragment" in info.value.message


def test_low_latency_auto_resolves_per_run() -> None:
    from orchestrator.transport.distributed import Cluster, low_latency_for
    from orchestrator.transport.session import LOW_LATENCY_MAX_BYTES

    spawned = parse_case(SPAWN)
    assert spawned.transport.low_latency == "auto"
    assert spawned.transport.poll_us == 1000.0
    # auto: on for spawned components whose messages fit, off otherwise
    assert low_latency_for(spawned) and low_latency_for(spawned, 861)
    too_many = LOW_LATENCY_MAX_BYTES // 24  # three float64 fields of this many nodes do not fit
    assert not low_latency_for(spawned, too_many)
    remote = parse_case(_two('endpoints = ["tcp/127.0.0.1:7451"]\n'))
    assert not low_latency_for(remote, 861)
    off = parse_case(f"{SPAWN}[transport]\nlow_latency = false\n")
    assert not low_latency_for(off, 861)
    forced = parse_case(f"{SPAWN}[transport]\nlow_latency = true\n")
    assert low_latency_for(forced, 861)
    with pytest.raises(SetupError) as info:
        low_latency_for(forced, too_many)
    assert info.value.field == "transport.low_latency" and "set it to false" in str(info.value)
    # a Cluster made directly turns it on only when the case says true
    assert not Cluster(spawned).low_latency and Cluster(forced).low_latency


def test_low_latency_session_settings_reach_zenoh() -> None:
    on = build_config(SessionSettings(listen=("tcp/127.0.0.1:7451",), low_latency=True))
    off = build_config(SessionSettings(listen=("tcp/127.0.0.1:7451",)))
    assert on.get_json("transport/unicast/lowlatency") == "true"
    assert on.get_json("transport/unicast/qos/enabled") == "false"
    assert off.get_json("transport/unicast/lowlatency") == "false"


def test_an_ensemble_refuses_forced_low_latency(tmp_path) -> None:
    from orchestrator.transport.ensemble import check_ensemble

    forced = parse_case(f"{SPAWN}[transport]\nlow_latency = true\n")
    with pytest.raises(SetupError) as info:
        check_ensemble([forced])
    assert info.value.field.endswith("transport.low_latency") and "ensemble" in info.value.message
    check_ensemble([parse_case(SPAWN)])  # auto: the ensemble runs without it


def test_low_latency_auto_is_off_for_routers_extra_links_and_fmu_structures(tmp_path) -> None:
    from orchestrator.transport.distributed import low_latency_for

    (tmp_path / "panel.fmu").write_bytes(b"x")
    for structure in (
        'router = "tcp/127.0.0.1:7447"\n',
        'connect = ["tcp/127.0.0.1:7460"]\n',
        'fmu = "panel.fmu"\n',
    ):
        text = (
            f'[components.structure]\nwhere = "spawn"\n{structure}'
            '[components.fluid]\nwhere = "spawn"\n'
        )
        if "router" in structure:
            text += 'router = "tcp/127.0.0.1:7447"\n'
        case = parse_case(text, tmp_path)
        assert not low_latency_for(case, 861), structure
    # an FMU structure's state snapshots are too large for it: true is refused
    with pytest.raises(SetupError) as info:
        parse_case(
            '[components.structure]\nwhere = "spawn"\nfmu = "panel.fmu"\n'
            '[components.fluid]\nwhere = "spawn"\n[transport]\nlow_latency = true\n',
            tmp_path,
        )
    assert info.value.field == "transport.low_latency" and "FMU" in info.value.message


def test_any_ensemble_member_forcing_low_latency_is_refused() -> None:
    from orchestrator.transport.ensemble import check_ensemble

    ok = parse_case(SPAWN)
    forced = parse_case(f"{SPAWN}[transport]\nlow_latency = true\n")
    with pytest.raises(SetupError) as info:
        check_ensemble([ok, forced])
    assert info.value.field == "ensemble.cases[1].transport.low_latency"


def test_poll_us_is_bounded() -> None:
    with pytest.raises(SetupError) as info:
        parse_case(f"{SPAWN}[transport]\npoll_us = 2e6\n")
    assert info.value.field == "transport.poll_us"
