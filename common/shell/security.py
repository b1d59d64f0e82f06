"""Zenoh security settings: mutual TLS and access control by certificate identity.

Plain functions that build Zenoh 1.x configuration dictionaries, and one that
writes them as ready JSON5 files (``--zenoh-config FILE`` of every node).
``docs/security.md`` explains the deployment and what this does and does not
protect against; ``tests/nodes/test_security.py`` shows it with real sessions.

Identities: every node has a certificate from the deployment's CA
(``teleop certs DIR``) whose **common name** is ``teleop-<role>-<robot>``,
e.g. ``teleop-master-r1``. Zenoh's access control (``access_control``) matches
the common name of the certificate the *remote* end of each link presented.

Speech acts. A link joins a node acting as the **commander** (the master, or
the netem session that forwards the master's commands to the slave) and a
node acting as the **reporter** (the slave, or the netem session that forwards
the slave's reports to the master). What each may say on robot ``R``:

====================================  ==============================  ==================================
message (Zenoh ACL name)              commander                       reporter
====================================  ==============================  ==================================
``put``                               ``teleop/R/cmd``, ``/model``    ``teleop/R/state``, ``/params``, ``/frame``
``liveliness_token``                  ``teleop/R/alive/master``       ``teleop/R/alive/slave``
``declare_subscriber``                ``state``, ``params``, ``frame``  ``cmd``, ``model``
``declare_liveliness_subscriber``     ``teleop/R/alive/slave``        ``teleop/R/alive/master``
====================================  ==============================  ==================================

A node's ACL lets in (``ingress``) from a remote exactly what the remote's
role may say, and lets out (``egress``) toward it exactly what its own role
may say; everything else is denied (``default_permission: "deny"``), including
queries, replies, deletes and any other key. A remote whose certificate
common name is not listed gets the default, deny, on everything: it is
connected (TLS accepted it) but can neither publish, subscribe nor see tokens.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROLES = ("master", "slave", "netem", "router")
M2S_CHANNELS = ("cmd", "model")  # published by the master
S2M_CHANNELS = ("state", "params", "frame")  # published by the slave
SIDES = ("commander", "reporter")
FLOWS = ("ingress", "egress")

DEFAULT_PORT = 7447  # the slave's (or the router's) TLS listener
DEFAULT_NETEM_PORT = 7448  # netem's master-side TLS listener

# the files write_configs makes: name -> (certificate role, description)
CONFIG_FILES = {
    "master": ("master", "master, peer mode, connects to the slave (or, with --connect, to netem)"),
    "slave": ("slave", "slave, peer mode, listens for the master (or netem)"),
    "netem-master": ("netem", "netem's master-side session: listens for the master"),
    "netem-slave": ("netem", "netem's slave-side session: connects to the slave"),
    "router": ("router", "a Zenoh router between master and slave (zenohd, or any node in router mode)"),
    "master-client": ("master", "master, client mode, connects to the router"),
    "slave-client": ("slave", "slave, client mode, connects to the router"),
}


def common_name(role: str, robot: str) -> str:
    """Certificate common name of ``role`` for ``robot``: ``teleop-<role>-<robot>``."""
    if role not in ROLES:
        raise ValueError(f"role {role!r} is not one of {', '.join(ROLES)}")
    return f"teleop-{role}-{robot}"


def _key(robot: str, what: str) -> str:
    return f"teleop/{robot}/{what}"


def tls_config(role: str, certs_dir, *, verify_name: bool = True) -> dict:
    """``transport.link.tls`` for a node holding ``role``'s certificate in ``certs_dir``.

    The same certificate and key serve for listening and for connecting, so a
    node can do either. ``enable_mtls`` makes a listener demand a client
    certificate signed by ``ca.pem`` (and a connecting node always checks the
    listener's). ``verify_name_on_connect``: the host in the endpoint a node
    connects to must be in the listener's subjectAltName.
    ``close_link_on_expiration``: a link closes when the peer's certificate
    expires, instead of living on.
    """
    if role not in ROLES:
        raise ValueError(f"role {role!r} is not one of {', '.join(ROLES)}")
    d = str(certs_dir).rstrip("/") or "/"
    cert, key = f"{d}/{role}.pem", f"{d}/{role}.key"
    return {
        "root_ca_certificate": f"{d}/ca.pem",
        "listen_private_key": key,
        "listen_certificate": cert,
        "connect_private_key": key,
        "connect_certificate": cert,
        "enable_mtls": True,
        "verify_name_on_connect": bool(verify_name),
        "close_link_on_expiration": True,
    }


def speech(robot: str, side: str) -> list[tuple[str, list[str]]]:
    """What a ``side`` (``commander`` or ``reporter``) may say: ``[(message, key_exprs), ...]``."""
    if side not in SIDES:
        raise ValueError(f"side {side!r} is not one of {', '.join(SIDES)}")
    own, other = (M2S_CHANNELS, S2M_CHANNELS) if side == "commander" else (S2M_CHANNELS, M2S_CHANNELS)
    own_token, other_token = ("alive/master", "alive/slave") if side == "commander" else ("alive/slave",
                                                                                          "alive/master")
    return [
        ("put", [_key(robot, c) for c in own]),
        ("liveliness_token", [_key(robot, own_token)]),
        ("declare_subscriber", [_key(robot, c) for c in other]),
        ("declare_liveliness_subscriber", [_key(robot, other_token)]),
    ]


def _rule_id(side: str, message: str, flow: str) -> str:
    return f"{side}-{message}-{flow}"


def acl_rules(robot: str) -> list[dict]:
    """Every allow rule: each side's speech, once per flow (16 rules)."""
    rules = []
    for side in SIDES:
        for message, keys in speech(robot, side):
            for flow in FLOWS:
                rules.append({"id": _rule_id(side, message, flow), "messages": [message], "flows": [flow],
                              "permission": "allow", "key_exprs": keys})
    return rules


def acl_config(robot: str, *, commanders=(), reporters=(), interfaces=None) -> dict:
    """``access_control`` for a node whose remotes are ``commanders`` / ``reporters`` (certificate CNs).

    From a remote commander the node accepts commander speech (ingress) and
    sends it reporter speech (egress), and the other way round for a remote
    reporter. ``interfaces`` (e.g. ``["eth1"]``) further restricts a subject to
    links on those network interfaces.
    """
    commanders, reporters = list(commanders), list(reporters)
    if set(commanders) & set(reporters):
        raise ValueError(f"an identity cannot be both commander and reporter: {set(commanders) & set(reporters)}")
    other = {"commander": "reporter", "reporter": "commander"}
    subjects, policies = [], []
    for side, names in (("commander", commanders), ("reporter", reporters)):
        if not names:
            continue
        subject = {"id": f"{side}s", "cert_common_names": names}
        if interfaces:
            subject["interfaces"] = list(interfaces)
        subjects.append(subject)
        rules = [_rule_id(side, m, "ingress") for m, _ in speech(robot, side)]
        rules += [_rule_id(other[side], m, "egress") for m, _ in speech(robot, other[side])]
        policies.append({"id": f"remote-{side}s", "rules": rules, "subjects": [f"{side}s"]})
    used = {r for p in policies for r in p["rules"]}
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": [r for r in acl_rules(robot) if r["id"] in used],
        "subjects": subjects,
        "policies": policies,
    }


def node_config(role: str, certs_dir, *, mode: str, acl: dict, connect=(), listen=()) -> dict:
    """A whole Zenoh configuration: mode, endpoints, TLS only, no scouting, the ACL."""
    return {
        "mode": mode,
        "connect": {"endpoints": list(connect)},
        "listen": {"endpoints": list(listen)},
        # nodes meet only through explicit endpoints (and so never bypass netem)
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        # no plain tcp/udp link can be opened or accepted, even by a stray --listen flag
        "transport": {"link": {"protocols": ["tls"], "tls": tls_config(role, certs_dir)}},
        "access_control": acl,
    }


def deployment_configs(robot: str, certs_dir, *, slave_host: str = "localhost", router_host: str = "localhost",
                       port: int = DEFAULT_PORT, netem_port: int = DEFAULT_NETEM_PORT,
                       trust_netem: bool = True) -> dict[str, dict]:
    """Every file of :data:`CONFIG_FILES`: name -> config dict."""
    cn = {r: common_name(r, robot) for r in ROLES}

    def host(h: str) -> str:
        return f"[{h}]" if ":" in h and not h.startswith("[") else h

    slave_ep = f"tls/{host(slave_host)}:{port}"
    router_ep = f"tls/{host(router_host)}:{port}"
    forwarder = [cn["netem"]] if trust_netem else []
    return {
        "master": node_config("master", certs_dir, mode="peer", connect=[slave_ep],
                              acl=acl_config(robot, reporters=[cn["slave"], *forwarder])),
        "slave": node_config("slave", certs_dir, mode="peer", listen=[f"tls/0.0.0.0:{port}"],
                             acl=acl_config(robot, commanders=[cn["master"], *forwarder])),
        "netem-master": node_config("netem", certs_dir, mode="peer", listen=[f"tls/0.0.0.0:{netem_port}"],
                                    acl=acl_config(robot, commanders=[cn["master"]])),
        "netem-slave": node_config("netem", certs_dir, mode="peer", connect=[slave_ep],
                                   acl=acl_config(robot, reporters=[cn["slave"]])),
        "router": node_config("router", certs_dir, mode="router", listen=[f"tls/0.0.0.0:{port}"],
                              acl=acl_config(robot, commanders=[cn["master"]], reporters=[cn["slave"]])),
        "master-client": node_config("master", certs_dir, mode="client", connect=[router_ep],
                                     acl=acl_config(robot, reporters=[cn["router"]])),
        "slave-client": node_config("slave", certs_dir, mode="client", connect=[router_ep],
                                    acl=acl_config(robot, commanders=[cn["router"]])),
    }


def to_json5(name: str, conf: dict, *, robot: str) -> str:
    """The file text: a comment saying what it is, then the config as JSON (valid JSON5)."""
    role, what = CONFIG_FILES.get(name, (name, ""))
    head = [f"// Zenoh configuration: {what}.",
            f"// Robot {robot}; certificate of role '{role}' (CN {common_name(role, robot)}).",
            "// Generated by common/shell/security.py (teleop certs); see docs/security.md.",
            "// Use: teleop <node> --zenoh-config THIS_FILE (--connect/--listen flags override the endpoints)."]
    return "\n".join(head) + "\n" + json.dumps(conf, indent=2) + "\n"


def write_configs(out_dir, *, robot: str = "r1", certs_dir=None, **kw) -> list[Path]:
    """Write ``<name>.json5`` for every file of :data:`CONFIG_FILES` into ``out_dir``.

    ``certs_dir`` is the path written into the files (default: ``out_dir``'s
    absolute path); other keywords go to :func:`deployment_configs`.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    confs = deployment_configs(robot, certs_dir if certs_dir is not None else out.resolve(), **kw)
    paths = []
    for name, conf in confs.items():
        p = out / f"{name}.json5"
        p.write_text(to_json5(name, conf, robot=robot))
        paths.append(p)
    return paths


# deploy/ holds these, made with placeholders (tests check they match this code)
DEPLOY_PLACEHOLDERS = {"robot": "r1", "certs_dir": "CERTS_DIR", "slave_host": "SLAVE_HOST",
                       "router_host": "ROUTER_HOST"}


def write_deploy_examples(out_dir) -> list[Path]:
    """Regenerate the example files of ``deploy/`` (placeholders CERTS_DIR, SLAVE_HOST, ROUTER_HOST)."""
    return write_configs(out_dir, **DEPLOY_PLACEHOLDERS)


if __name__ == "__main__":  # pragma: no cover - python -m common.shell.security deploy
    for p in write_deploy_examples(sys.argv[1] if len(sys.argv) > 1 else "deploy"):
        print(p)
