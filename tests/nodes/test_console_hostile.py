"""The console beyond loopback and under many clients (issue 13, items 7 and 11), with real HTTP requests.

Item 7: bound beyond loopback, the console used to switch its Host check off
and to compare a POST's Origin with the request's own Host: a page from
anywhere that rebinds its DNS name to the console's address (DNS rebinding)
sent a matching Host and Origin and could drive the arm and post models.
Item 11: 100 SSE clients made the master's loop miss 8-34 % of its periods,
and idle connections held a thread each with no timeout.
"""

from __future__ import annotations

import http.client
import json
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from tests.helpers.faults import Node, ReferenceLoops, measured, nodes, robot_id, wait_until
from tests.helpers.nodes import ROOT

pytestmark = pytest.mark.network


class _Master:  # what request_model needs of a master: nothing here (the loop would apply the change)
    pass


def _console(**kw):
    from master.console import Console

    return Console(0, master=_Master(), info={"robot": "t", "terms_available": ["coulomb"]}, guard_env={},
                   **kw).start()


def _req(port, method, path, host, headers=None, body=None):
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    h = {"Host": host}
    h.update(headers or {})
    c.request(method, path, body=body, headers=h)
    r = c.getresponse()
    b = r.read()
    c.close()
    return r.status, b


def _post(port, path, host, obj, headers=None):
    h = {"Content-Type": "application/json"}
    h.update(headers or {})
    return _req(port, "POST", path, host, h, json.dumps(obj).encode())[0]


def test_a_wildcard_bind_without_an_allowed_host_refuses_to_start():
    with pytest.raises(ValueError, match="--console-allow-host"):
        _console(bind="0.0.0.0")


def test_beyond_loopback_every_request_needs_the_token_and_an_allowed_host_and_origin():
    con = _console(bind="0.0.0.0", allow_hosts=["teleop.lab"])
    try:
        P, tok = con.port, con.guard.token
        good, evil = f"teleop.lab:{P}", f"evil.example:{P}"
        assert tok and len(tok) >= 24 and f"?token={tok}" in con.url  # made at start, printed in the URL
        # without the token: nothing, not even the page or its assets
        for path in ("/", "/static/console.js", "/api/state", "/events", "/frames.mjpg"):
            assert _req(P, "GET", path, good)[0] == 401, path
        assert _post(P, "/api/drive", good, {"x_m": 0.05, "active": True}) == 401
        # with it (query parameter, as the page's URL has it; or header): the page, whose assets carry it too
        st, page = _req(P, "GET", f"/?token={tok}", good)
        assert st == 200 and f"/static/console.js?token={tok}".encode() in page
        assert _req(P, "GET", f"/static/console.js?token={tok}", good)[0] == 200
        assert _req(P, "GET", "/api/state", good, {"X-Teleop-Token": tok})[0] == 200
        wrong = tok[:-1] + ("y" if tok.endswith("x") else "x")  # one character off (the token may end in x: 1 in 64)
        assert _req(P, "GET", "/api/state", good, {"X-Teleop-Token": wrong})[0] == 401
        # DNS rebinding: the attacker's page sends its own name as Host and as Origin -- refused even with the token
        assert _req(P, "GET", f"/api/state?token={tok}", evil)[0] == 421
        assert _post(P, "/api/model", evil, {"add": "coulomb"}, {"Origin": f"http://{evil}",
                                                                  "X-Teleop-Token": tok}) == 421
        # an allowed Host with a foreign Origin (the Origin is compared with the allow-list, not with Host)
        assert _post(P, "/api/drive", good, {"x_m": 0.05}, {"Origin": f"http://{evil}", "X-Teleop-Token": tok}) == 403
        assert _post(P, "/api/model", good, {"add": "coulomb"}, {"Origin": f"http://{good}",
                                                                  "X-Teleop-Token": tok}) == 200
        assert con.guard.refused["token"] >= 7 and con.guard.refused["host"] == 2 and con.guard.refused["origin"] == 1
    finally:
        con.close()


def test_on_loopback_the_console_works_as_before_without_a_token():
    con = _console()
    try:
        P = con.port
        assert con.guard.token is None and "token" not in con.url
        assert _req(P, "GET", "/", f"127.0.0.1:{P}")[0] == 200
        assert _req(P, "GET", "/api/state", f"localhost:{P}")[0] == 200
        assert _req(P, "GET", "/api/state", f"evil.example:{P}")[0] == 421
        assert _post(P, "/api/model", f"127.0.0.1:{P}", {"add": "coulomb"},
                     {"Origin": f"http://evil.example:{P}"}) == 403
    finally:
        con.close()


def test_the_master_beyond_loopback_prints_a_url_with_its_token_and_refuses_a_bare_wildcard(tmp_path):
    r = subprocess.run([sys.executable, "-m", "common.app.cli", "master", "--robot", "x", "--no-record", "--console",
                        "0", "--console-bind", "0.0.0.0", "--duration", "1"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "--console-allow-host" in r.stderr and "Traceback" not in r.stderr, r.stderr
    with nodes() as ns:
        m = Node("master", ["--robot", robot_id("ct"), "--console", "0", "--console-bind", "0.0.0.0",
                            "--console-allow-host", "teleop.lab", "--status-every", "0.2", "--stats",
                            str(tmp_path / "master.json")], tmp_path)
        ns.append(m)
        m.wait_for("console on ")
        line = m.lines("console on ")[0]
        assert "?token=" in line and len(line.split("?token=")[1].strip()) >= 24
        tok = line.split("?token=")[1].strip()
        m.wait_for(" f_v ", 20.0)  # status lines ran meanwhile
        assert m.interrupt() == 0
        # printed once, for the operator; in no other log line, and not in the stats file (issue 13, leftover (c))
        assert m.text().count(tok) == 1, [ln for ln in m.text().splitlines() if tok in ln]
        stats = (tmp_path / "master.json").read_text()
        assert tok not in stats and '"token_required": true' in stats


def _threads():
    return threading.active_count()


def test_event_streams_are_capped_and_idle_connections_free_their_threads_after_the_timeout():
    con = _console(idle_timeout_s=1.0)
    try:
        P = con.port
        base = _threads()
        conns, codes = [], []
        for _ in range(20):
            c = http.client.HTTPConnection("127.0.0.1", P, timeout=10)
            c.request("GET", "/events", headers={"Host": f"127.0.0.1:{P}"})
            r = c.getresponse()
            codes.append(r.status)
            if r.status == 200:
                conns.append((c, r))
            else:
                r.read()
                c.close()
        assert codes.count(200) == 8 and codes.count(503) == 12, codes
        assert con.guard.streams["sse"] == 8
        # idle connections that never send a request: each held a thread for good before
        idle = [socket.create_connection(("127.0.0.1", P)) for _ in range(15)]
        assert wait_until(lambda: _threads() >= base + 8 + 15, 5.0)
        peak = _threads()
        assert wait_until(lambda: _threads() <= base + 8, 1.0 + 4.0), (_threads(), base)  # the idle ones: gone
        # streams whose client stopped reading end on the same timeout once their socket buffer is full; the ones
        # read on keep going; closing them frees the cap
        for c, r in conns:
            r.close()
            c.close()
        assert wait_until(lambda: con.guard.streams["sse"] == 0, 15.0), con.guard.streams
        assert wait_until(lambda: _threads() <= base + 1, 5.0), (_threads(), base)
        c = http.client.HTTPConnection("127.0.0.1", P, timeout=10)
        c.request("GET", "/events", headers={"Host": f"127.0.0.1:{P}"})
        assert c.getresponse().status == 200
        c.close()
        for s in idle:
            s.close()
        measured("console-idle", threads_base=base, threads_peak=peak, threads_after_timeout=_threads())
    finally:
        con.close()


def test_connections_beyond_the_cap_are_closed_unanswered():
    from master.console_guard import MAX_CONNECTIONS

    con = _console(idle_timeout_s=3.0)
    try:
        base = _threads()
        idle = [socket.create_connection(("127.0.0.1", con.port)) for _ in range(MAX_CONNECTIONS + 40)]
        time.sleep(0.5)
        assert _threads() <= base + MAX_CONNECTIONS + 1, (_threads(), base)
        assert con.guard.refused["connections"] >= 40 - 1
        for s in idle:
            s.close()
    finally:
        con.close()


SSE_CLIENTS = r"""
import http.client, sys, threading, time
port, n = int(sys.argv[1]), int(sys.argv[2])
ok = [0]
def one():
    try:
        c = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        c.request("GET", "/events", headers={"Host": f"127.0.0.1:{port}"}); r = c.getresponse()
        if r.status != 200:
            r.read(); return
        ok[0] += 1
        while r.read1(65536): pass
    except Exception:
        pass
ths = [threading.Thread(target=one, daemon=True) for _ in range(n)]
for t in ths: t.start()
time.sleep(2.0)
print("streams", ok[0], flush=True)
sys.stdin.read()
"""


def test_a_hundred_event_stream_clients_do_not_make_the_master_loop_miss_periods(tmp_path):
    with nodes() as ns:
        m = Node("master", ["--robot", robot_id("sse"), "--console", "0", "--status-every", "0"], tmp_path)
        ns.append(m)
        m.wait_for("console on ")
        port = int(m.lines("console on ")[0].split("127.0.0.1:")[1].split("/")[0])
        refs = ReferenceLoops(tmp_path)
        ns.append(refs)
        cl = subprocess.Popen([sys.executable, "-c", SSE_CLIENTS, str(port), "100"], stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)
        try:
            streams = int(cl.stdout.readline().split()[1])
            m.signal(signal.SIGUSR1)
            refs.reset()
            time.sleep(6.0)
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
            c.request("GET", "/api/loop", headers={"Host": f"127.0.0.1:{port}"})
            loop = json.loads(c.getresponse().read())
            c.close()
            ref = refs.stop()
        finally:
            cl.kill()
            cl.wait()
    measured("console-100-sse", streams_served=streams, master_loop=loop, bare_loop=ref["idle"], busy_loop=ref["busy"])
    assert streams == 8
    # a 1 kHz loop on this shared machine misses some periods by itself: the worse of the reference loops beside it
    # (tests.helpers.faults.ReferenceLoops; the busy one at least as busy as the master) is the reference
    assert ref["cpu_pct"] >= loop["cpu_pct"], (loop, ref)
    # and the master's process also runs the eight stream threads, which take the GIL to write each event: the
    # reference loops have no such threads. Master minus the worse reference, four reruns on 12-25: -0.74 to +0.18
    # points; one fresh-clone make test the same day: +2.4 (3.68 % against 1.30 %, a noisy window of 6 s). Held,
    # as the model-change test holds its slave, to 3 points (what the stream cap guards against is a loop starved
    # by a thread per client)
    assert loop["missed_pct"] <= ref["missed_pct"] + 3.0, (loop, ref)
