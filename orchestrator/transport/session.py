"""Zenoh session settings: the embedded loopback default and multi-host options.

The default is what a user gets with nothing installed but the Python package:
peer mode, explicit TCP endpoints on 127.0.0.1, multicast scouting off (so a run
never discovers, or is discovered by, anything it was not told about), and a
short transport lease so that a stopped process is declared dead quickly.

For multi-host runs the settings take other endpoints, an optional router,
TLS certificates and a zenoh access-control file; ``docs/distributed.md`` has a
working example of each.
"""

from __future__ import annotations

import json
import logging
import os
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from components.errors import SetupError

log = logging.getLogger(__name__)

DEFAULT_LEASE_S = 1.0
"""Transport lease, in s: a peer silent for this long (a SIGSTOPped process) is
dropped and its liveliness tokens vanish. Keep-alives go out 4 times per lease."""


ZENOH_RUNTIME = (
    "(rx: (handover: app), tx: (handover: app), net: (handover: app), "
    "acc: (handover: app), app: (worker_threads: 1))"
)
"""Zenoh's runtimes in this process, unless ``ZENOH_RUNTIME`` is already set:
everything on one worker thread. A step's message then goes from the socket to
the waiting Python thread without hopping through zenoh's rx, tx and network
threads (by default about five threads per process, all woken every message);
on the 2-core development machine (alternating runs of benchmarks/bench_transport.py's
floor and distributed blocks) this took the bare ping-pong from 70-200 to 50-55 us
and a distributed RC-19 step from 165-375 to 140-175 us. Read once, when the
process opens its first session; spawned processes inherit it."""


LOW_LATENCY_MAX_BYTES = 45_000
"""Largest message, in bytes, a run with ``low_latency`` may send: zenoh's
low-latency transport has no fragmentation, so a message over its batch is
not delivered. Measured over TCP loopback with zenoh's shared memory off
(eclipse-zenoh 1.10): 49 000 bytes arrived, 50 000 did not; this keeps a
margin below that."""


@dataclass(frozen=True)
class TlsSettings:
    """TLS files for ``tls/...`` endpoints (PEM paths).

    Parameters
    ----------
    root_ca : str
        CA certificate that signed the peers' certificates.
    certificate, private_key : str, optional
        This process's certificate and key: needed to listen on a ``tls/``
        endpoint, and on both sides for mutual TLS.
    mutual : bool
        Mutual TLS: a listener requires the connecting side's certificate,
        signed by ``root_ca`` (zenoh's ``enable_mtls``); needs ``certificate``
        and ``private_key``.
    verify_name_on_connect : bool
        Check that the certificate of the endpoint connected to names its host
        (subjectAltName DNS name or IP address); zenoh's default, keep it on
        unless the certificates cannot name the hosts.
    """

    root_ca: str
    certificate: str | None = None
    private_key: str | None = None
    mutual: bool = False
    verify_name_on_connect: bool = True


@dataclass(frozen=True)
class SessionSettings:
    """How one process joins the zenoh network of a run.

    Parameters
    ----------
    listen : tuple of str
        Endpoints this process listens on (``tcp/127.0.0.1:7447``, ``tls/host:7447``).
        Empty: listen nowhere (the process only connects out).
    connect : tuple of str
        Endpoints of other processes (or a router) to connect to; zenoh retries
        until they are up.
    mode : str
        ``"peer"`` (default), ``"client"`` (everything through a router) or
        ``"router"`` (a zenoh router, :mod:`orchestrator.transport.router`). A
        peer with a ``router`` and no ``listen`` endpoints runs as a client of
        that router: it can be reached only through the router, and zenoh
        forwards to such a process only in client mode.
    router : str, optional
        Endpoint of a zenoh router (``panel-cosim router`` or ``zenohd``), added
        to ``connect``.
    lease_s : float
        Transport lease, in s (see :data:`DEFAULT_LEASE_S`).
    tls : TlsSettings, optional
        Certificates for ``tls/`` endpoints.
    access_control : str, optional
        Path of a JSON5 file with zenoh's ``access_control`` object.
    config_file : str, optional
        A full zenoh JSON5 config applied first (the settings above override it).
    low_latency : bool
        Zenoh's low-latency unicast transport (``transport/unicast/lowlatency``,
        with QoS off as it requires): a put writes to the socket from the
        calling thread instead of handing the message to zenoh's transmit
        task. It does not fragment: every message must fit in one batch (64
        kB) or travel through shared memory; see :data:`LOW_LATENCY_MAX_BYTES`.
        Both ends of a link must enable it (zenoh falls back otherwise).
    """

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    mode: str = "peer"
    router: str | None = None
    lease_s: float = DEFAULT_LEASE_S
    tls: TlsSettings | None = None
    access_control: str | None = None
    config_file: str | None = None
    low_latency: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago on ``host`` (for spawned processes)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def loopback_endpoint(port: int) -> str:
    """``tcp/127.0.0.1:<port>``."""
    return f"tcp/127.0.0.1:{port}"


def _read_json5_file(what: str, path: str) -> str:
    p = Path(path)
    if not p.is_file():
        raise SetupError(what, f"file {path!r} not found")
    return p.read_text()


def build_config(settings: SessionSettings) -> zenoh.Config:
    """Translate :class:`SessionSettings` into a :class:`zenoh.Config`.

    Raises
    ------
    SetupError
        An unknown mode, a non-positive lease, a missing TLS or ACL file, or a
        value zenoh rejects; the text names the setting.
    """
    if settings.mode not in ("peer", "client", "router"):
        raise SetupError(
            "transport.mode", f"must be 'peer', 'client' or 'router', got {settings.mode!r}"
        )
    if not settings.lease_s > 0:
        raise SetupError("transport.lease_s", f"must be > 0, got {settings.lease_s}")
    if settings.config_file:
        text = _read_json5_file("transport.config_file", settings.config_file)
        try:
            config = zenoh.Config.from_json5(text)
        except Exception as exc:
            raise SetupError("transport.config_file", f"zenoh rejected it: {exc}") from None
    else:
        config = zenoh.Config()
    mode = effective_mode(settings)
    connect = list(settings.connect) + ([settings.router] if settings.router else [])
    if mode == "client" and settings.router:
        # a client keeps one link, to the first endpoint it reaches: the router
        connect = [settings.router]
    lease_ms = max(int(round(settings.lease_s * 1000)), 100)
    entries: list[tuple[str, str, Any]] = [
        ("transport.mode", "mode", mode),
        ("transport.listen", "listen/endpoints", list(settings.listen)),
        ("transport.connect", "connect/endpoints", connect),
        ("transport.scouting", "scouting/multicast/enabled", False),
        ("transport.lease_s", "transport/link/tx/lease", lease_ms),
        ("transport.lease_s", "transport/link/tx/keep_alive", 4),
    ]
    if settings.low_latency:
        entries.append(("transport.low_latency", "transport/unicast/lowlatency", True))
        entries.append(("transport.low_latency", "transport/unicast/qos/enabled", False))
    tls = settings.tls
    if tls is not None:
        tls_prefix = "transport/link/tls"
        entries.append(("tls.root_ca", f"{tls_prefix}/root_ca_certificate", tls.root_ca))
        if tls.certificate or tls.private_key:
            if not (tls.certificate and tls.private_key):
                raise SetupError("tls", "certificate and private_key go together")
            for role in ("listen", "connect"):
                entries.append(
                    ("tls.certificate", f"{tls_prefix}/{role}_certificate", tls.certificate)
                )
                entries.append(
                    ("tls.private_key", f"{tls_prefix}/{role}_private_key", tls.private_key)
                )
        if tls.mutual and not tls.certificate:
            raise SetupError(
                "tls.mutual", "needs certificate and private_key (both sides show one)"
            )
        entries.append(("tls.mutual", f"{tls_prefix}/enable_mtls", bool(tls.mutual)))
        entries.append(
            (
                "tls.verify_name_on_connect",
                f"{tls_prefix}/verify_name_on_connect",
                bool(tls.verify_name_on_connect),
            )
        )
        for name in ("root_ca", "certificate", "private_key"):
            path = getattr(tls, name)
            if path and not Path(path).is_file():
                raise SetupError(f"tls.{name}", f"file {path!r} not found")
    for key, value in settings.extra.items():
        entries.append((f"transport.extra.{key}", key, value))
    for what, key, value in entries:
        try:
            config.insert_json5(key, json.dumps(value))
        except Exception as exc:
            raise SetupError(what, f"zenoh rejected {key} = {value!r}: {exc}") from None
    if settings.access_control:
        text = _read_json5_file("access_control", settings.access_control)
        try:
            config.insert_json5("access_control", text)
        except Exception as exc:
            raise SetupError("access_control", f"zenoh rejected the ACL file: {exc}") from None
    return config


def effective_mode(settings: SessionSettings) -> str:
    """The zenoh mode ``settings`` open: ``settings.mode``, except that a peer
    with a router and no listen endpoints is a client of the router."""
    if settings.mode == "peer" and settings.router and not settings.listen:
        return "client"
    return settings.mode


def open_session(settings: SessionSettings) -> zenoh.Session:
    """Open a zenoh session with :func:`build_config`.

    Raises
    ------
    SetupError
        Zenoh could not open the session (e.g. a listen port already in use).
    """
    config = build_config(settings)
    os.environ.setdefault("ZENOH_RUNTIME", ZENOH_RUNTIME)
    try:
        return zenoh.open(config)
    except Exception as exc:
        raise SetupError(
            "transport.endpoints",
            f"cannot open a zenoh session (listen {list(settings.listen)}, "
            f"connect {list(settings.connect)}): {exc}",
        ) from None


def peer_settings(
    listen: Sequence[str], connect: Sequence[str], *, lease_s: float = DEFAULT_LEASE_S
) -> SessionSettings:
    """Loopback peer settings (the embedded default)."""
    return SessionSettings(listen=tuple(listen), connect=tuple(connect), lease_s=lease_s)
