"""Mutual TLS and access control, shown with real Zenoh sessions on loopback.

Every party (slave, master, router, intruders) is its own Python process with
its own Zenoh runtime, started from ``PARTY`` below: it opens a session from a
config file (+ endpoint overrides), subscribes, declares tokens, publishes a
tagged message every 20 ms, and prints what it sees as JSON lines. The
authorised parties use the files ``teleop certs`` writes; intruders use
permissive configs of their own (an attacker controls its own configuration),
so what stops them is the *other* side's TLS and ACL.

A claim that something "never arrives" is only checked while the authorised
traffic on the same link is seen to arrive, so a dead link cannot pass for a
secure one.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from common.app import certs_cmd as certs_cli
from common.shell import security

pytestmark = pytest.mark.network

ROOT = Path(__file__).resolve().parents[2]
ROBOT = "r1"
K = {c: f"teleop/{ROBOT}/{c}" for c in ("cmd", "model", "state", "params", "frame")}
ALIVE_MASTER, ALIVE_SLAVE = f"teleop/{ROBOT}/alive/master", f"teleop/{ROBOT}/alive/slave"

PARTY = r"""
import json, sys, threading, time, zenoh
spec = json.loads(sys.argv[1])
def out(**ev):
    sys.stdout.write(json.dumps(ev) + "\n"); sys.stdout.flush()
conf = zenoh.Config.from_file(spec["config"])
for k, v in spec.get("set", {}).items():
    conf.insert_json5(k, json.dumps(v))
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
try:
    session = zenoh.open(conf)
except Exception as e:
    out(ev="open_failed", error=str(e)); sys.exit(3)
with session as s:
    rx = lambda smp: out(ev="rx", key=str(smp.key_expr), payload=smp.payload.to_bytes().decode())
    tok = lambda smp: out(ev="token", key=str(smp.key_expr), alive=smp.kind == zenoh.SampleKind.PUT)
    keep = [s.declare_subscriber(k, rx) for k in spec.get("sub", [])]
    keep += [s.liveliness().declare_subscriber(k, tok, history=True) for k in spec.get("lsub", [])]
    keep += [s.liveliness().declare_token(k) for k in spec.get("tokens", [])]
    pubs = [(k, s.declare_publisher(k)) for k in spec.get("pub", [])]
    out(ev="ready", zid=str(s.zid()))
    last, i, t_end = None, 0, time.monotonic() + spec.get("max_s", 30.0)
    while not stop.is_set() and time.monotonic() < t_end:
        peers = sorted(str(z) for z in list(s.info.peers_zid()) + list(s.info.routers_zid()))
        if peers != last:
            out(ev="peers", zids=peers); last = peers
        for k, p in pubs:
            p.put(f"{spec['tag']}#{i}")
        i += 1
        if i % 10 == 0:
            out(ev="sent", n=i)
        stop.wait(0.02)
    out(ev="done", sent=i)
"""


# ---------------------------------------------------------------------------------------------- harness


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Party:
    """One Zenoh process; its events (JSON lines) collected by a reader thread."""

    def __init__(self, name: str, spec: dict):
        self.name = name
        self.events: list[dict] = []
        self._lock = threading.Lock()
        self.spec = spec = {"tag": name, **spec}
        self.proc = subprocess.Popen([sys.executable, "-c", PARTY, json.dumps(spec)], cwd=ROOT,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            try:
                ev = json.loads(line)
            except ValueError:
                continue
            with self._lock:
                self.events.append(ev)

    def _evs(self, kind: str) -> list[dict]:
        with self._lock:
            return [e for e in self.events if e.get("ev") == kind]

    def wait(self, pred, timeout: float = 10.0, what: str = "") -> None:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if pred():
                return
            if self.proc.poll() is not None and not pred():
                break
            time.sleep(0.02)
        raise AssertionError(f"{self.name}: timed out waiting for {what or pred}; events {self.events[-8:]}; "
                             f"stderr {self.stderr_tail()}")

    def wait_ready(self) -> "Party":
        self.wait(lambda: self._evs("ready") or self._evs("open_failed"), what="ready")
        assert not self._evs("open_failed"), f"{self.name}: {self._evs('open_failed')}"
        return self

    def received(self, key: str, tag: str | None = None) -> list[str]:
        return [e["payload"] for e in self._evs("rx")
                if e["key"] == key and (tag is None or e["payload"].startswith(tag + "#"))]

    def tags_received(self) -> set[str]:
        """Who the messages received came from (a session also delivers its own puts: left out)."""
        return {e["payload"].split("#")[0] for e in self._evs("rx")} - {self.name}

    def tokens_seen(self) -> set[str]:
        """Liveliness tokens seen alive (the party's own tokens left out)."""
        return {e["key"] for e in self._evs("token") if e["alive"]} - set(self.spec.get("tokens", []))

    def peers_ever(self) -> set[str]:
        return {z for e in self._evs("peers") for z in e["zids"]}

    def sent(self) -> int:
        s = self._evs("sent")
        return s[-1]["n"] if s else 0

    @property
    def zid(self) -> str:
        return self._evs("ready")[0]["zid"]

    def stderr_tail(self) -> str:
        if self.proc.poll() is None:
            return "(running)"
        return (self.proc.stderr.read() or "")[-500:]

    def stop(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._reader.join(timeout=2)


@pytest.fixture
def parties():
    """Start parties with ``parties(name, spec)``; all are stopped at the end, whatever happens."""
    started: list[Party] = []

    def start(name: str, spec: dict) -> Party:
        p = Party(name, spec)
        started.append(p)
        return p

    yield start
    for p in started:
        try:
            p.stop()
        except Exception:  # pragma: no cover - still stop the others
            p.proc.kill()


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """``teleop certs`` run twice: the deployment's CA (with its configs) and an unrelated CA."""
    d = tmp_path_factory.mktemp("pki")
    assert certs_cli.main([str(d / "ours"), "--robot", ROBOT, "--days", "2"]) == 0
    assert certs_cli.main([str(d / "foreign"), "--robot", ROBOT, "--days", "2", "--no-configs"]) == 0
    return d


def ours(pki, name: str) -> str:
    return str(pki / "ours" / name)


def attacker_config(pki, path: Path, *, cert_dir: str | None, role: str = "", mode: str = "peer",
                    trust: str = "ours") -> str:
    """A permissive config an attacker would write: TLS, optionally a certificate, no ACL."""
    tls = {"root_ca_certificate": str(pki / trust / "ca.pem")}
    if cert_dir:
        tls.update({"connect_certificate": str(pki / cert_dir / f"{role}.pem"),
                    "connect_private_key": str(pki / cert_dir / f"{role}.key"),
                    "listen_certificate": str(pki / cert_dir / f"{role}.pem"),
                    "listen_private_key": str(pki / cert_dir / f"{role}.key"), "enable_mtls": True})
    conf = {"mode": mode, "scouting": {"multicast": {"enabled": False}}, "transport": {"link": {"tls": tls}}}
    path.write_text(json.dumps(conf))
    return str(path)


def slave_spec(pki, listen: str, **extra) -> dict:
    return {"config": ours(pki, "slave.json5"), "set": {"listen/endpoints": [listen]},
            "sub": [K["cmd"], K["model"]], "pub": [K["state"], K["params"], K["frame"]],
            "tokens": [ALIVE_SLAVE], "lsub": [ALIVE_MASTER], **extra}


def master_spec(pki, connect: str, config: str = "master.json5", **extra) -> dict:
    return {"config": ours(pki, config), "set": {"connect/endpoints": [connect]},
            "sub": [K["state"], K["params"], K["frame"]], "pub": [K["cmd"], K["model"]],
            "tokens": [ALIVE_MASTER], "lsub": [ALIVE_SLAVE], **extra}


def intruder_spec(config: str, connect: str, **extra) -> dict:
    """Publishes commands and a fake master token, and tries to listen to everything."""
    return {"config": config, "set": {"connect/endpoints": [connect]}, "pub": [K["cmd"], K["model"]],
            "sub": ["teleop/**"], "tokens": [ALIVE_MASTER], "lsub": ["teleop/**"], **extra}


def until(pred, timeout: float = 10.0, what: str = "") -> None:
    t_end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > t_end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


# ---------------------------------------------------------------------------------------------- claims


def test_a_peer_without_a_certificate_cannot_connect(pki, parties, tmp_path):
    ep = f"tls/127.0.0.1:{free_port()}"
    slave = parties("slave", slave_spec(pki, ep)).wait_ready()
    nocert = parties("nocert", intruder_spec(attacker_config(pki, tmp_path / "nocert.json5", cert_dir=None),
                                             ep)).wait_ready()
    plain = parties("plain", intruder_spec(attacker_config(pki, tmp_path / "plain.json5", cert_dir=None),
                                           ep.replace("tls/", "tcp/"))).wait_ready()
    master = parties("master", master_spec(pki, ep)).wait_ready()
    # the slave is reachable: the authorised master's commands arrive ...
    slave.wait(lambda: len(slave.received(K["cmd"], "master")) >= 10, what="master's commands")
    # ... while both intruders have been publishing for a while
    until(lambda: nocert.sent() >= 50 and plain.sent() >= 50, what="intruders publishing")
    assert slave.tags_received() == {"master"}
    assert slave.peers_ever() == {master.zid}, "only the master ever had a session with the slave"
    assert nocert.peers_ever() == set() and plain.peers_ever() == set()
    assert nocert.tags_received() == set() and plain.tags_received() == set()
    assert ALIVE_MASTER in slave.tokens_seen() and nocert.tokens_seen() == set()


@pytest.mark.parametrize("stolen_role", ["router", "slave"])
def test_a_valid_certificate_without_the_master_identity_cannot_move_the_arm(pki, parties, tmp_path, stolen_role):
    ep = f"tls/127.0.0.1:{free_port()}"
    slave = parties("slave", slave_spec(pki, ep, lsub=["teleop/**"])).wait_ready()
    intruder = parties("intruder", intruder_spec(
        attacker_config(pki, tmp_path / "intruder.json5", cert_dir="ours", role=stolen_role), ep)).wait_ready()
    # TLS accepts the certificate: the intruder does get a session with the slave ...
    intruder.wait(lambda: slave.zid in intruder.peers_ever(), what="intruder's session with the slave")
    until(lambda: intruder.sent() >= 20, what="intruder publishing alone")
    assert ALIVE_MASTER not in slave.tokens_seen(), "the intruder's fake master token is not believed"
    master = parties("master", master_spec(pki, ep)).wait_ready()
    slave.wait(lambda: len(slave.received(K["cmd"], "master")) >= 10 and slave.received(K["model"], "master"),
               what="master's cmd and model")
    n0 = intruder.sent()
    until(lambda: intruder.sent() >= n0 + 50, what="intruder publishing while the master is connected")
    # ... but the ACL lets nothing of its speech in: no cmd, no model, no fake master token,
    # and it is told nothing: no state, no token (its subscriptions are refused)
    assert slave.received(K["cmd"], "intruder") == [] and slave.received(K["model"], "intruder") == []
    assert slave.tags_received() == {"master"}
    assert intruder.tags_received() == set()
    assert intruder.tokens_seen() == set()
    assert master.zid in slave.peers_ever() and intruder.zid in slave.peers_ever()
    assert len(master.received(K["state"], "slave")) > 0, "the authorised pair works as before"


def test_only_the_slave_identity_feeds_the_master_state(pki, parties, tmp_path):
    ep_slave, ep_master = f"tls/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    # the slave also subscribes to state, to see whether the master can publish any
    slave = parties("slave", slave_spec(pki, ep_slave, sub=[K["cmd"], K["model"], K["state"]])).wait_ready()
    # the master also listens, so that an impostor holding the master's own key can reach it
    master = parties("master", master_spec(pki, ep_slave, pub=[K["cmd"], K["state"]],
                                           set={"connect/endpoints": [ep_slave],
                                                "listen/endpoints": [ep_master]})).wait_ready()
    impostor_spec = intruder_spec(attacker_config(pki, tmp_path / "impostor.json5", cert_dir="ours",
                                                  role="master"), ep_master, pub=[K["state"], K["params"]])
    impostor = parties("impostor", impostor_spec).wait_ready()
    impostor.wait(lambda: master.zid in impostor.peers_ever(), what="impostor's session with the master")
    for k in (K["state"], K["params"], K["frame"]):
        master.wait(lambda: len(master.received(k, "slave")) >= 5, what=f"slave's {k}")
    assert ALIVE_SLAVE in master.tokens_seen()
    n0 = impostor.sent()
    until(lambda: impostor.sent() >= n0 + 50, what="impostor publishing state")
    assert master.tags_received() == {"slave"}, "state/params only from the slave's identity"
    # and the master identity's state goes nowhere, not even to a slave-side subscriber of state
    assert slave.received(K["state"], "master") == [] and slave.tags_received() == {"master"}


def test_a_certificate_from_another_ca_is_refused(pki, parties, tmp_path):
    ep = f"tls/127.0.0.1:{free_port()}"
    slave = parties("slave", slave_spec(pki, ep)).wait_ready()
    # right common name (teleop-master-r1), wrong CA; it even trusts our CA for the slave's certificate
    forged = parties("forged", intruder_spec(
        attacker_config(pki, tmp_path / "forged.json5", cert_dir="foreign", role="master"), ep)).wait_ready()
    master = parties("master", master_spec(pki, ep)).wait_ready()
    slave.wait(lambda: len(slave.received(K["cmd"], "master")) >= 10, what="master's commands")
    until(lambda: forged.sent() >= 50, what="forged master publishing")
    assert forged.peers_ever() == set() and slave.peers_ever() == {master.zid}
    assert slave.tags_received() == {"master"}

    # the other way round: a fake slave with another CA's certificate gets no session with the real master
    ep2 = f"tls/127.0.0.1:{free_port()}"
    fake_slave = parties("fakeslave", {
        "config": attacker_config(pki, tmp_path / "fakeslave.json5", cert_dir="foreign", role="slave",
                                  trust="foreign"),
        "set": {"listen/endpoints": [ep2]}, "sub": ["teleop/**"], "pub": [K["state"]]}).wait_ready()
    master2 = parties("master2", master_spec(pki, ep2)).wait_ready()
    until(lambda: master2.sent() >= 50, what="master trying the fake slave")
    assert master2.peers_ever() == set() and fake_slave.peers_ever() == set()
    assert fake_slave.tags_received() == set() and master2.tags_received() == set()


def test_a_master_refuses_a_slave_whose_certificate_does_not_name_the_host(pki, parties):
    # 127.0.0.2 is a loopback address, but not in the slave certificate's subjectAltName
    try:
        with socket.socket() as s:
            s.bind(("127.0.0.2", 0))
    except OSError:
        pytest.skip("127.0.0.2 is not a local address here")
    ep = f"tls/127.0.0.2:{free_port()}"
    slave = parties("slave", slave_spec(pki, ep)).wait_ready()
    master = parties("master", master_spec(pki, ep)).wait_ready()
    until(lambda: master.sent() >= 50, what="master trying to connect")
    assert master.peers_ever() == set() and slave.received(K["cmd"]) == []


def test_the_router_forwards_commands_only_from_the_master_identity(pki, parties, tmp_path):
    ep = f"tls/127.0.0.1:{free_port()}"
    parties("router", {"config": ours(pki, "router.json5"), "set": {"listen/endpoints": [ep]}}).wait_ready()
    slave = parties("slave", {**slave_spec(pki, ep), "config": ours(pki, "slave-client.json5"),
                              "set": {"connect/endpoints": [ep]}}).wait_ready()
    # netem's certificate: valid, but the router's ACL names only the master as commander
    intruder = parties("intruder", intruder_spec(
        attacker_config(pki, tmp_path / "intr.json5", cert_dir="ours", role="netem", mode="client"),
        ep)).wait_ready()
    master = parties("master", master_spec(pki, ep, config="master-client.json5")).wait_ready()
    slave.wait(lambda: len(slave.received(K["cmd"], "master")) >= 10, what="master's commands via the router")
    master.wait(lambda: len(master.received(K["state"], "slave")) >= 10, what="slave's state via the router")
    assert ALIVE_MASTER in slave.tokens_seen() and ALIVE_SLAVE in master.tokens_seen()
    intruder.wait(lambda: len(intruder.peers_ever()) == 1, what="intruder's session with the router")
    n0 = intruder.sent()
    until(lambda: intruder.sent() >= n0 + 50, what="intruder publishing")
    assert slave.tags_received() == {"master"} and master.tags_received() == {"slave"}
    assert intruder.tags_received() == set() and intruder.tokens_seen() == set()


def test_netem_forwards_both_ways_with_its_own_identity(pki, parties):
    ep_slave, ep_netem = f"tls/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}"
    slave = parties("slave", slave_spec(pki, ep_slave)).wait_ready()
    netem = subprocess.Popen(
        [sys.executable, "-m", "common.app.cli", "netem", "--robot", ROBOT, "--delay", "0.05", "--status-every", "0",
         "--duration", "20", "--master-zenoh-config", ours(pki, "netem-master.json5"),
         "--slave-zenoh-config", ours(pki, "netem-slave.json5"),
         "--master-listen", ep_netem, "--slave-connect", ep_slave],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        master = parties("master", master_spec(pki, ep_netem)).wait_ready()
        slave.wait(lambda: len(slave.received(K["cmd"], "master")) >= 10, timeout=15, what="cmd through netem")
        master.wait(lambda: len(master.received(K["state"], "slave")) >= 10, what="state through netem")
        assert ALIVE_MASTER in slave.tokens_seen() and ALIVE_SLAVE in master.tokens_seen()
        assert master.zid not in slave.peers_ever(), "master and slave meet only through netem"
    finally:
        netem.terminate()
        try:
            netem.communicate(timeout=5)
        except subprocess.TimeoutExpired:
            netem.kill()
            netem.communicate(timeout=5)


# ---------------------------------------------------------------------------------------------- the files


def test_certificates_carry_the_role_identity_and_the_hosts(tmp_path):
    d = tmp_path / "c"
    assert certs_cli.main([str(d), "--robot", "arm7", "--days", "3", "--hosts", "10.0.0.2", "slave.lab",
                           "--no-configs"]) == 0
    for role in certs_cli.ROLES:
        text = subprocess.run(["openssl", "x509", "-in", str(d / f"{role}.pem"), "-noout", "-subject", "-ext",
                               "subjectAltName,extendedKeyUsage"], capture_output=True, text=True,
                              check=True).stdout
        assert f"CN = teleop-{role}-arm7" in text or f"CN=teleop-{role}-arm7" in text
        for name in ("DNS:localhost", "IP Address:127.0.0.1", "IP Address:10.0.0.2", "DNS:slave.lab"):
            assert name in text
        assert "TLS Web Server Authentication" in text and "TLS Web Client Authentication" in text
        subprocess.run(["openssl", "verify", "-CAfile", str(d / "ca.pem"), str(d / f"{role}.pem")], check=True,
                       capture_output=True)
        assert (d / f"{role}.key").stat().st_mode & 0o077 == 0, "private keys are not readable by others"
    # re-issuing keeps the CA, so the hosts' ca.pem stays valid
    ca = (d / "ca.pem").read_bytes()
    assert certs_cli.main([str(d), "--robot", "arm7", "--no-configs"]) == 0
    assert (d / "ca.pem").read_bytes() == ca


def test_a_bad_host_name_is_refused_with_one_line(tmp_path, capsys):
    assert certs_cli.main([str(tmp_path / "c"), "--hosts", "bad host"]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0


def test_every_generated_config_loads_in_zenoh(pki):
    import zenoh

    for name in security.CONFIG_FILES:
        conf = zenoh.Config.from_file(ours(pki, f"{name}.json5"))
        acl = json.loads(conf.get_json("access_control"))
        assert acl["enabled"] is True and acl["default_permission"] == "deny"
        tls = json.loads(conf.get_json("transport/link/tls"))
        assert tls["enable_mtls"] is True and tls["root_ca_certificate"].endswith("/ca.pem")
        assert json.loads(conf.get_json("transport/link/protocols")) == ["tls"]


def test_deploy_examples_are_what_the_code_generates(tmp_path):
    made = security.write_deploy_examples(tmp_path)
    for p in made:
        shipped = ROOT / "deploy" / p.name
        assert shipped.is_file(), f"deploy/{p.name} missing: python -m common.shell.security deploy"
        assert shipped.read_text() == p.read_text(), f"deploy/{p.name} is stale: python -m common.shell.security deploy"


def test_the_acl_lets_the_master_command_and_the_slave_report_nothing_else():
    acl = security.acl_config(ROBOT, commanders=["teleop-master-r1"], reporters=["teleop-slave-r1"])
    allowed: dict[tuple[str, str, str], set[str]] = {}
    by_id = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    for pol in acl["policies"]:
        for subj in pol["subjects"]:
            for cn in subjects[subj]:
                for rid in pol["rules"]:
                    r = by_id[rid]
                    assert r["permission"] == "allow"
                    for m in r["messages"]:
                        for f in r["flows"]:
                            allowed.setdefault((cn, m, f), set()).update(r["key_exprs"])
    assert allowed[("teleop-master-r1", "put", "ingress")] == {K["cmd"], K["model"]}
    assert allowed[("teleop-slave-r1", "put", "ingress")] == {K["state"], K["params"], K["frame"]}
    assert allowed[("teleop-master-r1", "liveliness_token", "ingress")] == {ALIVE_MASTER}
    assert allowed[("teleop-slave-r1", "liveliness_token", "ingress")] == {ALIVE_SLAVE}
    # toward the master goes only the slave's speech, and the other way round
    assert allowed[("teleop-master-r1", "put", "egress")] == {K["state"], K["params"], K["frame"]}
    assert allowed[("teleop-slave-r1", "put", "egress")] == {K["cmd"], K["model"]}
    assert not any(m in ("query", "reply", "delete", "declare_queryable", "liveliness_query")
                   for (_, m, _) in allowed)
    with pytest.raises(ValueError):
        security.acl_config(ROBOT, commanders=["x"], reporters=["x"])
