"""`teleop certs DIR`: a test CA, a certificate per role and ready Zenoh configs.

    teleop certs DIR [--robot r1] [--days 365] [--hosts HOST ...] [--slave-host H] ...

Makes, with the ``openssl`` command-line tool (no Python dependency):

* ``DIR/ca.pem`` + ``DIR/ca.key``: a self-signed test certificate authority
  (EC P-256). An existing CA in DIR is reused (so certificates can be
  re-issued, e.g. with more hosts, without redistributing ``ca.pem``) unless
  ``--new-ca`` is given. ``ca.key`` never leaves the machine that runs this.
* ``DIR/<role>.pem`` + ``DIR/<role>.key`` for ``master``, ``slave``,
  ``netem`` and ``router``: common name ``teleop-<role>-<robot>`` (the
  identity Zenoh's access control matches), signed by the CA, usable as TLS
  server *and* client certificate (every node may listen or connect), with
  subjectAltName ``localhost``, ``127.0.0.1``, ``::1`` and every ``--hosts``
  entry (Zenoh checks the name in the endpoint a node connects to against
  the listening node's certificate).
* ``DIR/<role>.json5``: the Zenoh configuration of each node
  (:func:`common.shell.security.write_configs`; ``--zenoh-config FILE``).

Keys are written with mode 0600. See ``docs/security.md``.
"""

from __future__ import annotations

import argparse
import ipaddress
import os
import secrets
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROLES = ("master", "slave", "netem", "router")

# everything openssl needs, so that the system's openssl.cnf plays no part
_OPENSSL_CNF = """\
[req]
distinguished_name = dn
prompt = no
[dn]
[ca_ext]
basicConstraints = critical, CA:TRUE, pathlen:0
keyUsage = critical, keyCertSign, cRLSign
subjectKeyIdentifier = hash
[leaf_ext]
basicConstraints = critical, CA:FALSE
keyUsage = critical, digitalSignature
extendedKeyUsage = serverAuth, clientAuth
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid
subjectAltName = {san}
"""


class CertError(Exception):
    """openssl missing or failing, or a bad host name: one line for the user."""


def common_name(role: str, robot: str) -> str:
    """The certificate common name of a role: ``teleop-<role>-<robot>``."""
    from common.shell import security

    return security.common_name(role, robot)


def subject_alt_names(hosts=()) -> list[str]:
    """``DNS:``/``IP:`` entries: localhost, 127.0.0.1, ::1, then ``hosts`` (deduplicated)."""
    out: list[str] = []
    for h in ("localhost", "127.0.0.1", "::1", *hosts):
        h = str(h).strip().strip("[]")
        if not h:
            continue
        try:
            entry = f"IP:{ipaddress.ip_address(h)}"
        except ValueError:
            if any(c in h for c in " ,/:=\\\"'") or len(h) > 253:
                raise CertError(f"host {h!r} is neither an IP address nor a DNS name")
            entry = f"DNS:{h}"
        if entry not in out:
            out.append(entry)
    return out


def _openssl(*args: str, cwd: Path) -> None:
    exe = shutil.which("openssl")
    if exe is None:
        raise CertError("the openssl command is not installed (apt-get install openssl)")
    r = subprocess.run([exe, *args], cwd=cwd, capture_output=True, text=True)
    if r.returncode != 0:
        msg = (r.stderr or r.stdout).strip().splitlines()
        raise CertError(f"openssl {args[0]} failed: {msg[-1] if msg else r.returncode}")


def _new_key(path: Path, cwd: Path) -> None:
    _openssl("genpkey", "-algorithm", "EC", "-pkeyopt", "ec_paramgen_curve:P-256", "-out", str(path), cwd=cwd)
    os.chmod(path, 0o600)


def make_ca(out: Path, *, name: str, days: int, cnf: Path) -> None:
    _new_key(out / "ca.key", out)
    _openssl("req", "-config", str(cnf), "-x509", "-new", "-key", "ca.key", "-sha256", "-days", str(days),
             "-subj", f"/CN={name}", "-extensions", "ca_ext", "-set_serial", str(secrets.randbits(63)),
             "-out", "ca.pem", cwd=out)


def make_leaf(out: Path, stem: str, *, cn: str, days: int, cnf: Path) -> None:
    _new_key(out / f"{stem}.key", out)
    csr = out / f"{stem}.csr"
    try:
        _openssl("req", "-config", str(cnf), "-new", "-key", f"{stem}.key", "-subj", f"/CN={cn}",
                 "-out", csr.name, cwd=out)
        _openssl("x509", "-req", "-in", csr.name, "-CA", "ca.pem", "-CAkey", "ca.key", "-sha256",
                 "-days", str(days), "-set_serial", str(secrets.randbits(63)), "-extfile", str(cnf),
                 "-extensions", "leaf_ext", "-out", f"{stem}.pem", cwd=out)
    finally:
        csr.unlink(missing_ok=True)


def make_certs(out, *, robot: str = "r1", days: int = 365, hosts=(), roles=ROLES, new_ca: bool = False,
               log=print) -> dict[str, Path]:
    """CA (reused if present) and one certificate + key per role in ``out``; returns role -> .pem path."""
    from common import wire

    if not wire.is_valid_robot_id(robot):
        raise CertError(f"robot id {robot!r} must be 1..64 characters of [A-Za-z0-9_-]")
    if days < 1:
        raise CertError(f"--days must be at least 1, got {days}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    san = ", ".join(subject_alt_names(hosts))
    with tempfile.TemporaryDirectory(prefix="teleop-certs-") as tmp:
        cnf = Path(tmp) / "openssl.cnf"
        cnf.write_text(_OPENSSL_CNF.format(san=san))
        have_ca = (out / "ca.pem").is_file() and (out / "ca.key").is_file()
        if have_ca and not new_ca:
            log(f"teleop certs: reusing the CA in {out} (ca.pem, ca.key); --new-ca makes a new one")
        else:
            make_ca(out, name=f"teleop test CA {robot} {secrets.token_hex(4)}", days=days, cnf=cnf)
            log(f"teleop certs: new test CA {out / 'ca.pem'} (keep ca.key off the robot and operator hosts)")
        paths = {}
        for role in roles:
            cn = common_name(role, robot)
            make_leaf(out, role, cn=cn, days=days, cnf=cnf)
            paths[role] = out / f"{role}.pem"
            log(f"teleop certs: {role:6s} CN={cn}  {paths[role]}  {out / (role + '.key')}")
    log(f"teleop certs: subjectAltName {san}")
    return paths


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", metavar="DIR", help="output folder (created; an existing CA in it is reused)")
    p.add_argument("--robot", default="r1", help="robot id: certificates are for teleop-<role>-<robot> (default r1)")
    p.add_argument("--days", type=int, default=365, help="validity of the certificates, days (default 365)")
    p.add_argument("--hosts", nargs="*", default=[], metavar="HOST",
                   help="extra host names / IP addresses for the certificates' subjectAltName (every role), "
                        "e.g. --hosts 10.0.0.2 slave.lab; localhost, 127.0.0.1 and ::1 are always in")
    p.add_argument("--new-ca", action="store_true", help="make a new CA even if DIR has one (old certificates "
                   "then stop being accepted)")
    p.add_argument("--no-configs", action="store_true", help="write certificates only, no <role>.json5 files")
    p.add_argument("--certs-path", metavar="PATH", help="folder name written into the .json5 files (default: "
                   "DIR's absolute path; give the folder the files will be copied to on the hosts)")
    p.add_argument("--slave-host", default="localhost", metavar="HOST",
                   help="where the slave listens, as master and netem connect to it (default localhost)")
    p.add_argument("--router-host", default="localhost", metavar="HOST",
                   help="where the router listens, for the *-client.json5 files (default localhost)")
    p.add_argument("--port", type=int, default=7447, help="TLS port of the slave and of the router (default 7447)")
    p.add_argument("--netem-port", type=int, default=7448,
                   help="TLS port netem listens on for the master (default 7448)")
    p.add_argument("--no-netem", action="store_true", help="master.json5/slave.json5 do not trust the netem "
                   "identity (a direct link only)")


def run(args) -> int:
    from common.shell import security

    hosts = list(args.hosts)
    for h in (args.slave_host, args.router_host):
        if h not in hosts:
            hosts.append(h)
    try:
        make_certs(args.dir, robot=args.robot, days=args.days, hosts=hosts, new_ca=args.new_ca)
        if not args.no_configs:
            files = security.write_configs(
                args.dir, robot=args.robot, certs_dir=args.certs_path or str(Path(args.dir).resolve()),
                slave_host=args.slave_host, router_host=args.router_host, port=args.port,
                netem_port=args.netem_port, trust_netem=not args.no_netem)
            print(f"teleop certs: Zenoh configs {', '.join(f.name for f in files)} in {args.dir} "
                  "(give one to a node with --zenoh-config FILE)")
    except (CertError, ValueError) as e:
        print(f"teleop certs: error: {e}", file=sys.stderr)
        return 2
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="teleop certs", description=__doc__.strip().splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
