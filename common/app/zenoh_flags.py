"""The Zenoh flags of every node: ``--connect``/``--listen`` (repeatable), ``--mode``, ``--zenoh-config FILE``,
``--scout``; with a prefix (``--master-connect`` ...) for netem, which joins two networks.

The flags become a ``zenoh.Config`` through :func:`common.shell.zenoh_session.make_config`.
"""

from __future__ import annotations

import zenoh

from common.shell.zenoh_session import make_config

MODES = ("peer", "client", "router")


def add_zenoh_arguments(p, *, prefix: str = "", what: str = "", defaults: str = "") -> None:
    """``--connect``/``--listen`` (repeatable), ``--mode``; with ``prefix="master-"``
    the flags become ``--master-connect`` etc. (netem joins two networks)."""
    d = prefix.replace("-", "_")
    side = f" on the {what} side" if what else ""
    p.add_argument(f"--{prefix}connect", dest=f"{d}connect", action="append", default=[], metavar="ENDPOINT",
                   help=f"Zenoh endpoint to connect to{side}, e.g. tcp/10.0.0.2:7447 (repeatable){defaults}")
    p.add_argument(f"--{prefix}listen", dest=f"{d}listen", action="append", default=[], metavar="ENDPOINT",
                   help=f"Zenoh endpoint to listen on{side}, e.g. tcp/0.0.0.0:7447 (repeatable)")
    if not prefix:
        p.add_argument("--mode", choices=MODES, default=None,
                       help="Zenoh mode (default peer; use client with a router)")
        p.add_argument("--zenoh-config", metavar="FILE",
                       help="Zenoh JSON5 configuration file, passed through (TLS, access control, ...); "
                            "--connect/--listen/--mode given as flags override it")
        p.add_argument("--scout", action="store_true",
                       help="enable Zenoh multicast scouting and gossip (both off by default: nodes meet only "
                            "through explicit endpoints, so nothing can bypass teleop netem, and a node listens "
                            "only on --listen endpoints)")


def config_from_args(args, *, prefix: str = "", default_connect=(), default_listen=()) -> zenoh.Config:
    d = prefix.replace("-", "_")
    connect = getattr(args, f"{d}connect") or []
    listen = getattr(args, f"{d}listen") or []
    zfile = getattr(args, "zenoh_config", None)
    if not connect and not listen and not zfile:
        connect, listen = list(default_connect), list(default_listen)
    return make_config(connect, listen, mode=getattr(args, "mode", None), zenoh_config=zfile,
                       scout=getattr(args, "scout", False))
