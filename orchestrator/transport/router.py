"""``panel-cosim router``: a zenoh router from the Python package, no ``zenohd`` needed.

When the hosts of a run cannot all reach each other (firewalls, NAT), every
process connects to one router that all of them can reach, and the router
forwards the messages. This command runs that router inside zenoh-python
(``mode = "router"``), with multicast scouting off like every session of a
run, until Ctrl-C or SIGTERM::

    panel-cosim router --listen tcp/0.0.0.0:7447
    panel-cosim router --case case.toml      # the router, TLS and ACL of the case

With ``--case``, the router listens on the ``router`` endpoint(s) named in
the case's ``[components.*]`` tables and takes their ``tls`` (that of the
structure, else the fluid) and ``access_control`` settings (one file: the
components must not name different ones; ``--certificate`` / ``--private-key`` give the
router a certificate of its own, signed by the case's ``root_ca``). A
component with a router and no ``endpoints`` of its own is a zenoh client of
the router: it is reachable only through it.
"""

from __future__ import annotations

import argparse
import logging
import signal
import threading
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

import zenoh

from components.errors import SetupError
from orchestrator.transport.session import (
    DEFAULT_LEASE_S,
    SessionSettings,
    TlsSettings,
    open_session,
)

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
"""Where the router listens when neither ``--listen`` nor ``--case`` says."""

__all__ = [
    "DEFAULT_ENDPOINT",
    "open_router",
    "router_settings",
    "router_settings_of_case",
    "router_tls_component",
]


def router_settings(
    listen: Sequence[str] = (DEFAULT_ENDPOINT,),
    *,
    lease_s: float = DEFAULT_LEASE_S,
    tls: TlsSettings | None = None,
    access_control: str | None = None,
) -> SessionSettings:
    """Session settings of a router listening on ``listen``.

    Parameters
    ----------
    listen : sequence of str
        Endpoints the router listens on (at least one).
    lease_s : float
        The router's transport lease, s: how soon the processes notice a
        stopped router.
    tls : TlsSettings, optional
        Certificates, for ``tls/`` endpoints.
    access_control : str, optional
        A zenoh access-control JSON5 file, applied by the router to what it
        forwards.
    """
    if not listen:
        raise SetupError("--listen", "the router needs at least one endpoint to listen on")
    return SessionSettings(
        listen=tuple(listen),
        mode="router",
        lease_s=lease_s,
        tls=tls,
        access_control=access_control,
    )


def router_settings_of_case(case: Any) -> SessionSettings:
    """The router a case names: its ``router`` endpoints, with the TLS and
    access-control settings (and the shortest lease) of the components that use it.

    The router presents the certificate of the first of them (structure,
    then fluid) with a ``tls`` table (:func:`router_tls_component`).

    Raises
    ------
    SetupError
        No component of the case names a router, or the ones that do name
        different ``access_control`` files (the router enforces one).
    """
    named = _router_placements(case)
    placements = [p for _, p in named]
    if not placements:
        raise SetupError(
            "components.structure.router", "the case names no router (nor does the fluid's table)"
        )
    acls = [(n, p.access_control) for n, p in named if p.access_control]
    if len({acl for _, acl in acls}) > 1:
        (first, a), (second, b) = acls  # structure, fluid
        raise SetupError(
            f"components.{second}.access_control",
            f"{b!r} differs from components.{first}.access_control {a!r}; the router "
            "enforces one access-control file: give both components the same one",
        )
    tls = next((p.tls for p in placements if p.tls is not None), None)
    return router_settings(
        tuple(dict.fromkeys(p.router for p in placements)),
        lease_s=min(p.lease_s for p in placements),
        tls=None
        if tls is None
        else TlsSettings(
            root_ca=tls.root_ca,
            certificate=tls.certificate,
            private_key=tls.private_key,
            mutual=tls.mutual,
            verify_name_on_connect=tls.verify_name_on_connect,
        ),
        access_control=next((p.access_control for p in placements if p.access_control), None),
    )


def router_tls_component(case: Any) -> str | None:
    """The component (``"structure"`` or ``"fluid"``) whose TLS certificate
    the router of ``case`` presents unless given one of its own, or None
    when the router does not use TLS."""
    return next((n for n, p in _router_placements(case) if p.tls is not None), None)


def _router_placements(case: Any) -> list[tuple[str, Any]]:
    """(name, placement) of the case's components that name a router, structure first."""
    return [
        (n, getattr(case.components, n))
        for n in ("structure", "fluid")
        if getattr(case.components, n).router
    ]


def open_router(settings: SessionSettings) -> zenoh.Session:
    """Open a router session (``settings.mode`` must be ``"router"``); close it to stop."""
    if settings.mode != "router":
        raise SetupError(
            "transport.mode", f"a router session needs mode 'router', got {settings.mode!r}"
        )
    return open_session(settings)


def _serve(args: argparse.Namespace) -> int:
    if args.case is not None:
        from orchestrator.case import load_case

        case = load_case(args.case)
        settings = router_settings_of_case(case)
        if args.listen:
            settings = replace(settings, listen=tuple(args.listen))
        source = router_tls_component(case)
        if source is not None and args.certificate is None:
            cert = settings.tls.certificate
            if cert is None:
                text = (
                    f"the {source} component's tls table has no certificate to present: "
                    "give the router one with --certificate / --private-key"
                )
            else:
                text = (
                    f"presenting the {source} component's TLS certificate {cert} "
                    "(give the router its own with --certificate / --private-key)"
                )
            log.info("router: %s", text)
            print(f"panel-cosim router: {text}", flush=True)
    else:
        settings = router_settings(tuple(args.listen or (DEFAULT_ENDPOINT,)))
    if (args.certificate is None) != (args.private_key is None):
        raise SetupError("--certificate", "--certificate and --private-key go together")
    if args.certificate is not None:
        if settings.tls is None:
            raise SetupError("--certificate", "needs a case with tls tables (--case)")
        for flag, path in (
            ("--certificate", args.certificate),
            ("--private-key", args.private_key),
        ):
            if not Path(path).is_file():
                raise SetupError(flag, f"file not found: {path}")
        tls = replace(settings.tls, certificate=args.certificate, private_key=args.private_key)
        settings = replace(settings, tls=tls)
    if args.lease is not None:
        if not args.lease > 0:
            raise SetupError("--lease", f"must be > 0, got {args.lease}")
        settings = replace(settings, lease_s=float(args.lease))
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = open_router(settings)
    try:
        log.info("router %s listening on %s", session.info.zid(), list(settings.listen))
        print(
            f"panel-cosim router: listening on {', '.join(settings.listen)} (Ctrl-C to stop)",
            flush=True,
        )
        try:
            while not stop.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
        return 0
    finally:
        session.close()
        signal.signal(signal.SIGTERM, previous)


def register(subparsers: Any) -> None:
    """Add ``router`` to the ``panel-cosim`` command line."""
    p = subparsers.add_parser(
        "router",
        help="run a zenoh router (for hosts that cannot reach each other directly)",
        description="Run a zenoh router inside this process until Ctrl-C or SIGTERM.",
    )
    p.add_argument(
        "--listen",
        nargs="+",
        metavar="ENDPOINT",
        help=f"endpoints to listen on (default: the case's router, else {DEFAULT_ENDPOINT})",
    )
    p.add_argument("--case", help="take the router endpoint, TLS and access control from a case")
    p.add_argument(
        "--certificate",
        metavar="PEM",
        help="the router's own TLS certificate (default: the structure's, else the fluid's)",
    )
    p.add_argument("--private-key", metavar="PEM", help="its key (with --certificate)")
    p.add_argument("--lease", type=float, help=f"transport lease, s (default {DEFAULT_LEASE_S:g})")
    p.set_defaults(func=_serve)
