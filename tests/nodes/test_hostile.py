"""Valid-looking but hostile messages against real nodes over real Zenoh (issue 13, items 1, 2, 3, 5, 8).

Each message here passes :func:`common.wire.decode` and carries hostile
content. The attacker is a test-side Zenoh session on loopback; the nodes are
real ``teleop`` processes. After the hostile messages every node must still
run, the force sent to the operator's device must stay within its limit, and
the next legitimate message must still be accepted. Measured figures are
printed as ``MEASURED {...}`` lines (``pytest -s``) and collected in
docs/reliability.md. The plain-core versions are in tests/core/test_hostile_core.py.
"""

from __future__ import annotations

import http.client
import json
import socket
import struct
import threading
import time

import pytest

from common import wire
from common.app import build
from common.app import scenario as scenario_mod
from common.shell.zenoh_session import make_config
from tests.helpers.faults import Commander, Node, Tap, ep, free_ports, measured, nodes, robot_id, wait_until
from tests.helpers.nodes import read_json

import zenoh

pytestmark = pytest.mark.network

SEQ_MAX = 2**63 - 1
DEVICE_LIMIT_N = 12.0  # master.max_feedback_force_N of the paper scenario (master/haptic_limit.py)


class FakeSlave:
    """The test as the slave: listens, holds the slave's token, sends ``state`` at 100 Hz (seq from 0)."""

    def __init__(self, robot: str, port: int):
        self.session = zenoh.open(make_config(listen=[ep(port)]))
        self.robot = robot
        self.pub_state = self.session.declare_publisher(wire.key(robot, "state"))
        self.pub_params = self.session.declare_publisher(wire.key(robot, "params"))
        self.token = self.session.liveliness().declare_token(wire.alive_key(robot, "slave"))
        self.seq = 0
        self.hold: dict = {}  # fields the 100 Hz stream itself carries while set (a hostile value held, not a burst)
        self.t0 = time.monotonic()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def put_state(self, **kw) -> None:
        with self._lock:  # numbered and sent in one step: the test's puts and the thread's never swap places
            seq = kw.pop("seq", self.seq)
            if seq == self.seq:
                self.seq += 1
            msg = dict(seq=seq, t=time.monotonic() - self.t0, x_s=0.0, xd_s=0.0, f_s=0.0, motor_N=0.0, cmd_seq=-1,
                       cmd_age_s=0.0, in_contact=False, contact_position_m=None, watchdog="idle", limits=0)
            msg.update(kw)
            self.pub_state.put(wire.encode("state", **msg))

    def put_params(self, terms, theta, model_id=0, valid=True) -> None:
        n = len(theta)
        self.pub_params.put(wire.encode("params", seq=0, t=time.monotonic() - self.t0, model_id=model_id,
                                        terms=list(terms), theta=list(theta), stderr=[0.0] * n, valid=valid,
                                        reason="ok", cond=1.0, n_samples=100, window=100, identified=[True] * n))

    def _run(self) -> None:
        k = 0
        while not self._stop.is_set():
            target = self.t0 + k * 0.01
            now = time.monotonic()
            if target > now:
                time.sleep(target - now)
            k += 1
            self.put_state(**self.hold)

    def kill(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        try:
            self.token.undeclare()
            self.session.close()
        except Exception:
            pass


def _master(tmp_path, robot, port, name, *extra):
    return Node("master", ["--robot", robot, "--connect", ep(port), "--no-vision", "--status-every", "0.5",
                           "--stats", str(tmp_path / f"{name}.json"), *extra], tmp_path, name=name)


def _run_hostile_master(tmp_path, correction, inject):
    """A master in ``correction`` mode on a fake slave; ``inject(fake)`` sends the hostile messages 3 s in.
    Returns (stats, states the fake sent after the injection, alive after)."""
    robot = robot_id("hm")
    (port,) = free_ports(1)
    with nodes() as ns:
        fake = FakeSlave(robot, port)
        ns.append(fake)
        m = _master(tmp_path, robot, port, f"master-{correction}", "--correction", correction)
        ns.append(m)
        m.wait_for("running")
        assert wait_until(lambda: "link: rtt" in m.text() or "state age" in m.text(), 20.0), m.text()[-2000:]
        time.sleep(3.0)  # the scripted operator approaches and presses on the virtual object
        inject(fake)
        seq_after = fake.seq
        time.sleep(3.0)  # the operator keeps pressing on whatever the master now believes
        alive = m.alive()
        sent_after = fake.seq - seq_after
        assert m.interrupt() == 0, m.text()[-3000:]
        assert "Traceback" not in m.text(), m.text()[-3000:]
        return read_json(tmp_path / f"master-{correction}.json"), sent_after, alive


def test_item2_3_hostile_params_and_states_neither_stop_the_master_nor_push_the_hand_past_its_limit(tmp_path):
    def inject(fake):
        fake.put_params(["mass", "damping", "stiffness", "bogus_term"], [0.4, 5.0, 500.0, 1.0])  # unknown term
        fake.put_params(["mass", "mass", "stiffness"], [0.4, 0.4, 500.0])                        # repeated term
        fake.put_params(["mass", "damping", "stiffness", "stribeck(v_s=1e-300)"], [0.4, 5.0, 500.0, 1.0])
        fake.put_params(["mass", "damping", "stiffness"], [0.4, 5.0, 1e7])                      # 71 N before
        fake.put_state(contact_position_m=-0.5)                                                  # 200.7 N before
        fake.put_state(seq=SEQ_MAX)                                      # every later state ignored before
        time.sleep(0.5)
        fake.put_params(["mass", "damping", "stiffness"], [0.4, 5.0, 2e6])  # plausible but stiff: the layer caps it

    stats, sent_after, alive = _run_hostile_master(tmp_path, "full", inject)
    h = stats["haptic"]
    by_fault = stats["rejected"]["by_fault"]
    measured("hostile-master-full", alive=alive, device_peak_N=round(h["peak_out_N"], 2),
             model_peak_N=round(h["peak_in_N"], 1), clamped_periods=h["clamped"], refused=by_fault,
             params_used=stats["params_used"], states=stats["link"]["states"], sent_after=sent_after)
    assert alive
    assert h["peak_out_N"] <= DEVICE_LIMIT_N and h["nonfinite"] == 0
    assert by_fault.get("model_mismatch", 0) >= 2 and by_fault.get("implausible", 0) >= 2
    assert by_fault.get("seq_jump", 0) >= 1
    assert stats["params_used"] == 1  # the plausible one only
    # the next legitimate states were still accepted: every state sent after the hostile ones but the refused one
    assert stats["link"]["states"] >= 500 and stats["link"]["refused_states"] == 2


def test_item3_direct_mode_caps_a_measured_force_of_1e300(tmp_path):
    def inject(fake):
        # held by the stream for 0.5 s (~50 states), not a burst of 5: the master drains every state that arrived
        # before a period and reflects the newest, so a burst followed within one period by f_s = 0 (a loaded
        # machine delays a period by more than the 10 ms between states) was never reflected (flaky under load)
        fake.hold = {"f_s": 1e300}
        time.sleep(0.5)
        fake.hold = {}

    stats, _sent_after, alive = _run_hostile_master(tmp_path, "direct", inject)
    h = stats["haptic"]
    measured("hostile-master-direct", alive=alive, device_peak_N=round(h["peak_out_N"], 2),
             method_peak_N=h["peak_in_N"], clamped_periods=h["clamped"])
    assert alive and h["peak_in_N"] == 1e300
    assert h["peak_out_N"] <= DEVICE_LIMIT_N and h["clamped"] > 0


def _post(port, path, obj):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    c.request("POST", path, body=json.dumps(obj).encode(),
              headers={"Host": f"127.0.0.1:{port}", "Content-Type": "application/json"})
    r = c.getresponse()
    return r.status, json.loads(r.read())


def test_item1_8_hostile_term_specs_from_the_bus_or_the_console_stop_no_node(tmp_path):
    robot = robot_id("ht")
    sport, cport = free_ports(2)
    with nodes() as ns:
        slave = Node("slave", ["--robot", robot, "--listen", ep(sport), "--status-every", "0.5"], tmp_path,
                     name="slave")
        ns.append(slave)
        slave.wait_for("running")
        master = Node("master", ["--robot", robot, "--connect", ep(sport), "--no-vision", "--console", str(cport),
                                 "--diagnose-every", "0", "--status-every", "0.5"], tmp_path, name="master")
        ns.append(master)
        master.wait_for("console on")
        # an attacker on the slave's port: models the parser let through before, and SALS then raised on
        tap = Tap(robot, connect=[ep(sport)], channels=("state",))
        ns.append(tap)
        pub = tap.session.declare_publisher(wire.key(robot, "model"))
        for mid, spec in enumerate(["stribeck(v_s=1e-300)", "coulomb(v_s=nan)"], start=1):
            pub.put(wire.encode("model", seq=mid, t=0.0, model_id=mid,
                                terms=["mass", "damping", "stiffness", spec]))
        # the same through the console, and a spec longer than the wire carries (the encoder raised in the loop)
        codes = [_post(cport, "/api/model", {"add": spec})[0]
                 for spec in ("stribeck(v_s=1e-300)", "coulomb(v_s=nan)", "coulomb(v_s=0.002" + "0" * 60 + "1)")]
        time.sleep(3.0)  # the slave died 2 s after such a model, the master within 1 s of publishing one
        alive = (slave.alive(), master.alive())
        n0 = len(tap.of("state"))
        code_ok, _ = _post(cport, "/api/model", {"add": "coulomb"})
        slave.wait_for(": mass, damping, stiffness, coulomb", 10.0)  # the next legitimate model is taken
        measured("hostile-term-specs", slave_alive=alive[0], master_alive=alive[1], console_codes=codes,
                 legit_code=code_ok)
        assert alive == (True, True) and codes == [400, 400, 400] and code_ok == 200
        assert wait_until(lambda: len(tap.of("state")) > n0 + 50, 5.0)  # the slave still reports
        assert slave.lines("bad_term: model 1 refused") and slave.lines("model 2 refused")  # counted; logged at most 1/s
        assert slave.interrupt() == 0 and master.interrupt() == 0
        for n in (slave, master):
            assert "Traceback" not in n.text(), n.text()[-3000:]


def test_item5_a_cmd_seq_or_model_id_of_2_63_minus_1_disables_nothing_on_the_slave(tmp_path):
    robot = robot_id("hs")
    (port,) = free_ports(1)
    with nodes() as ns:
        slave = Node("slave", ["--robot", robot, "--listen", ep(port), "--state-rate", "1000", "--status-every",
                               "0.5"], tmp_path, name="slave")
        ns.append(slave)
        slave.wait_for("running")
        tap = Tap(robot, connect=[ep(port)])
        ns.append(tap)
        cmdr = Commander(tap.session, robot, lambda t: (0.01, 0.0))
        ns.append(cmdr)
        assert wait_until(lambda: (m := tap.last()) is not None and m["watchdog"] == "ok", 10.0)
        hostile = tap.session.declare_publisher(wire.key(robot, "cmd"))
        hostile.put(wire.encode("cmd", seq=SEQ_MAX, t=time.monotonic() - cmdr.t0, x_m=0.02, xd_m=0.0))
        hostile.put(wire.encode("cmd", seq=SEQ_MAX, t=-1e300, x_m=0.02, xd_m=0.0))  # refused as late too
        t_inj = time.monotonic()
        model = tap.session.declare_publisher(wire.key(robot, "model"))
        model.put(wire.encode("model", seq=0, t=0.0, model_id=SEQ_MAX, terms=["mass", "damping", "stiffness"]))
        time.sleep(1.0)
        after = tap.of("state", since=t_inj + 0.3)
        holding = [m for _, m in after if m["watchdog"] != "ok"]
        last_cmd = after[-1][1]["cmd_seq"]
        model.put(wire.encode("model", seq=1, t=0.0, model_id=1, terms=["mass", "damping", "stiffness", "coulomb"]))
        slave.wait_for("model 1: mass, damping, stiffness, coulomb", 10.0)
        measured("hostile-seq-slave", states_after=len(after), holding_after=len(holding), last_cmd_seq=last_cmd,
                 commands_sent=cmdr.seq, alive=slave.alive())
        assert slave.alive() and after and not holding
        assert last_cmd < SEQ_MAX and last_cmd >= cmdr.seq - 20  # the legitimate commands are still applied
        cmdr.stop()
        assert slave.interrupt() == 0
        assert slave.lines("seq_jump"), slave.text()[-2000:]


# ---------------------------------------------------------------------------------------------------------------
# item 16: console -- {"active": "false"}, HEAD /events, a client that resets its connection

@pytest.fixture()
def console():
    from master.console import Console, DrivenOperator

    sc = scenario_mod.load("quick", {})
    master, sim_op = build.master_from(sc)
    logs = []
    op = DrivenOperator(sim_op)
    con = Console(0, master=master, operator=op, log=logs.append, info={"robot": "t"}).start()
    try:
        yield con, op, logs
    finally:
        con.close()


def _http(con, method, path, body=None, headers=None):
    c = http.client.HTTPConnection("127.0.0.1", con.port, timeout=5)
    h = {"Host": f"127.0.0.1:{con.port}", **(headers or {})}
    c.request(method, path, body=body, headers=h)
    return c, c.getresponse()


def test_item16_active_false_as_a_string_is_refused_not_counted_as_active(console):
    con, op, _ = console
    for bad in ("false", "0", 1, None):
        _c, r = _http(con, "POST", "/api/drive", json.dumps({"x_m": 0.05, "active": bad}).encode(),
                      {"Content-Type": "application/json"})
        assert r.status == 400, bad
        r.read()
    assert op._active_req is False
    _c, r = _http(con, "POST", "/api/drive", json.dumps({"x_m": 0.05, "active": True}).encode(),
                  {"Content-Type": "application/json"})
    assert r.status == 200 and op._active_req is True


def test_item16_head_events_sends_headers_and_no_body(console):
    con, _op, _ = console
    s = socket.create_connection(("127.0.0.1", con.port), timeout=5)
    s.sendall(f"HEAD /events HTTP/1.1\r\nHost: 127.0.0.1:{con.port}\r\n\r\n".encode())
    got = b""
    end = time.monotonic() + 3.0
    s.settimeout(0.5)
    while time.monotonic() < end:
        try:
            b = s.recv(65536)
        except socket.timeout:
            continue
        if not b:
            break
        got += b
    s.close()
    head, _, body = got.partition(b"\r\n\r\n")
    assert head.startswith(b"HTTP/1.1 200") and b"text/event-stream" in head
    assert body == b"", body[:80]


def test_item16_a_client_that_resets_its_connection_leaves_no_traceback(console, capfd):
    con, _op, logs = console
    for _ in range(5):
        s = socket.create_connection(("127.0.0.1", con.port), timeout=5)
        s.sendall(b"POST /api/drive HTTP/1.1\r\nHost: 127.0.0.1:%d\r\nContent-Type: application/json\r\n"
                  b"Content-Length: 1000\r\n\r\n{\"x" % con.port)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))  # RST on close
        s.close()
    assert _wait(lambda: con.client_errors >= 1, 5.0)
    _c, r = _http(con, "GET", "/api/state")
    assert r.status == 200
    err = capfd.readouterr().err
    assert "Traceback" not in err and not any("Traceback" in ln for ln in logs)


def _wait(pred, timeout_s):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.02)
    return pred()
