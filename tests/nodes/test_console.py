"""The operator console (issue 6).

* In-process: the console's HTTP server on a master core driven by hand — the
  page, Server-Sent Events, MJPEG, the JSON API, what it refuses (wrong Host,
  another origin, not JSON, unknown terms), model changes queued for the loop,
  and the page driving the operator (with the script taking over again when
  the page falls silent).
* End to end in headless Chromium (Debian's ``chromium``, driven by
  Playwright with ``executable_path``; no browser is downloaded): a short
  ``teleop demo`` (1 s delay, the ``coulomb`` scenario); the page shows frames
  and traces that update, the diagnosis, "add" puts the effect into the
  running model, and the slave's estimates come back with the new term; the
  slider drives the master. ``TELEOP_CONSOLE_SCREENSHOT=docs/console.png``
  also saves the screenshot there (the README's).
"""

from __future__ import annotations

import http.client
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.helpers.nodes import ROOT, free_ports, robot_id, wait_until

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--disable-dev-shm-usage"]


# ---------------------------------------------------------------------------------------------
# in-process


class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


@pytest.fixture()
def console_on_a_core():
    from common.app import scenario as scenario_mod
    from common.app import build
    from master.console import Console, DrivenOperator

    sc = scenario_mod.load("quick", {})
    master, sim_op = build.master_from(sc)
    clock = _Clock()  # the loop's time: the console's operator reads no clock of its own
    op = DrivenOperator(sim_op)
    con = Console(0, master=master, operator=op, info={"robot": "t", "terms_available": ["coulomb"]}).start()
    state = {"f": 0.0}

    def run(n):
        for _ in range(n):
            t = clock.t
            x, v = op.step(t, state["f"])
            state["f"], _cmd = master.step(t, x, v)
            con.on_tick(t, x, state["f"])
            clock.t = t + sc.dt_s
        return x

    try:
        yield con, op, run, clock, master
    finally:
        con.close()


def _req(con, method, path, body=None, headers=None, read=True):
    c = http.client.HTTPConnection("127.0.0.1", con.port, timeout=10)
    h = {"Host": f"127.0.0.1:{con.port}"}
    h.update(headers or {})
    c.request(method, path, body=body, headers=h)
    r = c.getresponse()
    return r, (r.read() if read else None)


def _post(con, path, obj, headers=None):
    h = {"Content-Type": "application/json"}
    h.update(headers or {})
    r, b = _req(con, "POST", path, json.dumps(obj).encode(), h)
    return r.status, json.loads(b)


def test_console_serves_the_page_events_frames_and_refuses_what_it_should(console_on_a_core):
    from master.vision_worker import FrameSummary

    con, op, run, clock, master = console_on_a_core
    run(400)
    assert wait_until(lambda: con.state().get("seq"), 5.0)
    r, b = _req(con, "GET", "/")
    assert r.status == 200 and b"teleop console" in b and r.getheader("Content-Type").startswith("text/html")
    for name in ("console.js", "console.css"):
        r, b = _req(con, "GET", f"/static/{name}")
        assert r.status == 200 and len(b) > 500
    assert _req(con, "GET", "/static/../node.py")[0].status == 404
    st = con.state()
    assert st["model"]["master"]["terms"] == ["mass", "damping", "stiffness"]
    assert st["op"]["mode"] == "script" and st["link"]["states"] == 0
    # server-sent events: the history first, then updates at 25 Hz
    r, _ = _req(con, "GET", "/events", read=False)
    assert r.getheader("Content-Type") == "text/event-stream"
    buf = b""
    end = time.monotonic() + 5
    while buf.count(b"event: snap") < 2 and time.monotonic() < end:
        run(40)
        buf += r.read1(65536)
    assert b"event: init" in buf and buf.count(b"event: snap") >= 2
    init = json.loads(buf.split(b"event: init\ndata: ", 1)[1].split(b"\n\n", 1)[0])
    assert len(init["samples"]) >= 30 and init["info"]["robot"] == "t"
    r.close()
    # frames: the newest overlaid JPEG, alone and as MJPEG
    assert _req(con, "GET", "/frame.jpg")[0].status == 404
    jpeg = b"\xff\xd8" + b"x" * 1000 + b"\xff\xd9"
    con.on_frame(FrameSummary(1.0, 0.5, 0.4, {"arm_px": 0.1}, True), jpeg)
    r, b = _req(con, "GET", "/frame.jpg")
    assert r.status == 200 and b == jpeg
    r, _ = _req(con, "GET", "/frames.mjpg", read=False)
    assert r.getheader("Content-Type").startswith("multipart/x-mixed-replace")
    part = r.read1(65536)
    while jpeg not in part:
        part += r.read1(65536)
    assert part.startswith(b"--teleopframe\r\nContent-Type: image/jpeg")
    r.close()
    # refused: another Host (DNS rebinding), another origin, not JSON, unknown terms
    assert _req(con, "GET", "/", headers={"Host": "evil.example:80"})[0].status == 421
    assert _post(con, "/api/model", {"add": "coulomb"}, {"Origin": "http://evil.example"})[0] == 403
    r, _ = _req(con, "POST", "/api/model", b'{"add": "coulomb"}', {"Content-Type": "text/plain"})
    assert r.status == 415
    code, body = _post(con, "/api/model", {"add": "force_delay"})
    assert code == 400 and "unknown term" in body["error"]
    assert list(con.requests()) == []
    # a model change is queued for the loop, never applied by the HTTP thread
    code, body = _post(con, "/api/model", {"add": "coulomb"})
    assert code == 200 and body["terms"] == ["mass", "damping", "stiffness", "coulomb"]
    assert master.model_id == 0
    assert list(con.requests()) == [("add", "coulomb", [])]


def test_the_page_drives_the_operator_and_the_script_takes_over_when_it_falls_silent(console_on_a_core):
    con, op, run, clock, master = console_on_a_core
    run(100)
    code, body = _post(con, "/api/drive", {"x_m": 0.03, "active": True})
    assert code == 200 and body["target_m"] == pytest.approx(0.03)
    x = run(1500)  # 1.5 s at 0.1 m/s max: the hand has got there
    assert op.mode == "page" and op.takeovers == 1
    assert x == pytest.approx(0.03, abs=1e-3)
    assert _post(con, "/api/drive", {"x_m": 5.0, "active": True})[1]["target_m"] == op.max_m  # clamped
    clock.t += 5.0  # the page stopped refreshing: the script takes over and goes home
    run(10)
    assert op.mode == "script" and op.phase in ("release", "rest")
    for _ in range(200):  # back home, then it rests
        x = run(10)
        if op.phase == "rest":
            break
    assert op.phase == "rest" and abs(x) < 5e-3, (op.phase, x)


# ---------------------------------------------------------------------------------------------
# end to end in headless Chromium


def _chromium_skip_reason() -> str | None:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the playwright package is not installed (pip install playwright: it drives Debian's chromium)"
    if not os.path.exists(CHROMIUM):
        return "chromium is not installed (apt-get install chromium; make test does it when it can)"
    return None


# the pixels the <img> shows now (the MJPEG stream's current frame), drawn small into a canvas: cheaper for a
# 2-core machine than a screenshot
FRAME_PIXELS = """(() => { const img = document.getElementById('frame'); const c = document.createElement('canvas');
  c.width = 160; c.height = 120; const g = c.getContext('2d'); g.drawImage(img, 0, 0, 160, 120);
  return Array.from(g.getImageData(0, 0, 160, 120).data.filter((_, i) => i % 4 === 0)); })()"""


def _wait_js(page, expr: str, timeout_s: float, what: str):
    end = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < end:
        last = page.evaluate(expr)
        if last:
            return last
        time.sleep(0.25)
    raise AssertionError(f"{what}: still {last!r} after {timeout_s} s")


@pytest.mark.slow
@pytest.mark.network
def test_console_in_headless_chromium_during_a_demo_adds_an_effect_that_reaches_the_slave(tmp_path):
    reason = _chromium_skip_reason()
    if reason:
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    from common.shell.recording import read_recording

    (cport,) = free_ports(1)
    robot = robot_id("con")
    out = tmp_path / "demo"
    t_demo = time.monotonic()
    demo = subprocess.Popen([sys.executable, "-m", "common.app.cli", "demo", "--delay", "1", "--duration", "60",
                             "--scenario", "coulomb", "--console", str(cport), "--out", str(out), "--quiet",
                             "--no-plots", "--robot", robot], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    url = f"http://127.0.0.1:{cport}/"
    try:
        def up():
            try:
                c = http.client.HTTPConnection("127.0.0.1", cport, timeout=2)
                c.request("GET", "/api/state")
                return c.getresponse().status == 200
            except OSError:
                return False

        assert wait_until(up, 60, 0.2), "the console did not come up"
        with sync_playwright() as pw:
            ctx = pw.chromium.launch_persistent_context(str(tmp_path / "chromium-profile"), executable_path=CHROMIUM,
                                                        headless=True, args=CHROMIUM_ARGS,
                                                        viewport={"width": 1600, "height": 1100})
            try:
                page = ctx.new_page()
                errors = []
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.goto(url, wait_until="domcontentloaded")
                # telemetry and traces update
                _wait_js(page, "window.consoleStats && consoleStats.snaps > 5", 20, "snapshots")
                s1 = page.evaluate("[consoleStats.samplesRx, consoleStats.draws]")
                c1 = page.evaluate("document.getElementById('trace-pos').toDataURL()")
                # frames: the MJPEG stream shows 640x480 overlaid frames, and they change
                _wait_js(page, "document.getElementById('frame').naturalWidth === 640 && consoleStats.view.vision "
                               "&& consoleStats.view.vision.frame_seq > 2", 30, "camera frames")
                f1 = page.evaluate("consoleStats.view.vision.frame_seq")
                shot1 = page.evaluate(FRAME_PIXELS)
                time.sleep(1.5)
                s2 = page.evaluate("[consoleStats.samplesRx, consoleStats.draws]")
                c2 = page.evaluate("document.getElementById('trace-pos').toDataURL()")
                f2 = page.evaluate("consoleStats.view.vision.frame_seq")
                shot2 = page.evaluate(FRAME_PIXELS)
                assert s2[0] > s1[0] and s2[1] > s1[1] and c1 != c2, (s1, s2)
                assert f2 > f1 and shot1 != shot2
                # the diagnosis on what the master received (two contacts, if they come in time), then add its
                # effect to the running model
                _wait_js(page, "consoleStats.diag && !consoleStats.diag.error", 40, "a diagnosis")
                try:
                    _wait_js(page, "consoleStats.diag.contact_episodes >= 2", 25, "two contacts")
                except AssertionError:
                    pass
                rec_ok = page.evaluate("!document.getElementById('btn-add-rec').disabled")
                if rec_ok:
                    spec = page.get_attribute("#btn-add-rec", "data-spec")
                    page.click("#btn-add-rec")
                else:  # nothing recommended in this short window: add the hidden effect by hand
                    spec = "coulomb"
                    page.select_option("#add-select", "coulomb")
                    page.click("#btn-add")
                name = spec.split("(")[0]
                # the slave applies it and its estimates (params) come back with the new term
                _wait_js(page, f"consoleStats.view.model.slave && consoleStats.view.model.slave.model_id >= 1 && "
                               f"consoleStats.view.model.slave.terms.some(t => t.startsWith({json.dumps(name)}))",
                         35, f"the slave's estimates with {name}")
                _wait_js(page, f"document.getElementById('slave-terms').textContent.includes({json.dumps(name)})",
                         10, f"the slave's terms on the page with {name}")
                assert "model 1" in page.text_content("#model-log")
                time.sleep(4.0)  # the virtual model uses the new estimates; the error trace shows it a round trip later
                shot = page.screenshot(full_page=True)
                (tmp_path / "console.png").write_bytes(shot)
                dest = os.environ.get("TELEOP_CONSOLE_SCREENSHOT")
                if dest:
                    Path(dest).write_bytes(shot)
                # drive the master from the page: the operator follows the slider, the force bar shows the force
                page.check("#drive-toggle")
                page.evaluate("(() => { const s = document.getElementById('drive-slider'); s.value = 20; "
                              "s.dispatchEvent(new Event('input')); })()")
                _wait_js(page, "consoleStats.view.op.mode === 'page' && Math.abs(consoleStats.view.op.x_i - 0.02) "
                               "< 0.001", 15, "the operator driven from the page")
                page.uncheck("#drive-toggle")
                _wait_js(page, "consoleStats.view.op.mode === 'script'", 10, "the script back in control")
                assert not errors, errors
            finally:
                ctx.close()
        # all the page had to show is shown: stop the demo now (`kill -INT`, its documented early stop: the nodes
        # stop cleanly and the report covers what ran) rather than wait out its 60 s, which stay its margin for
        # the steps above on a loaded machine; a demo run to its end is tested in tests/nodes/test_nodes.py. Only
        # while the run surely goes on (its 60 s count from the master's start, after this Popen; 15 s margin): a
        # Ctrl-C after the run loop ended lands in the demo's stop and report, which it does not catch there
        if time.monotonic() - t_demo < 45.0:
            demo.send_signal(signal.SIGINT)
        demo_out, _ = demo.communicate(timeout=120)
        assert demo.returncode == 0, demo_out[-3000:]
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGINT)
            try:
                demo.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(demo.pid, signal.SIGKILL)
                demo.wait(timeout=10)
    # the slave's own record: it applied model 1, and its params carry the new term
    slave_log = (out / "logs" / "slave.log").read_text()
    assert "model 1:" in slave_log and name in slave_log.split("model 1:", 1)[1].splitlines()[0]
    params = [r.msg for r in read_recording(out / "recording" / "slave.mcap", [f"teleop/{robot}/params"])]
    assert any(p["model_id"] == 1 and any(t.startswith(name) for t in p["terms"]) for p in params)
    # the demo's report has the vision metrics, as teleop sim --camera
    m = json.loads((out / "metrics.json").read_text())
    assert m["vision"]["frames_ok"] > 50
    assert m["overlay_error_px"]["after"] is not None
    assert json.loads((out / "recording" / "master_stats.json").read_text())["console"]["model_requests"] >= 1


def test_the_diagnosis_reads_the_newest_run_of_slave_state_and_its_current_model(console_on_a_core):
    con, op, run, clock, master = console_on_a_core
    assert con.diagnosis_data() is None
    # 3 s of slave state, then the slave restarts (its clock starts again) and sends 2 s more
    for i in range(300):
        con.on_state(0.01 * i, {"t": 0.01 * i, "x_s": 0.001 * i, "f_s": 0.0, "in_contact": False}, None)
    for i in range(200):
        con.on_state(3.0 + 0.01 * i, {"t": 0.01 * i, "x_s": 0.0, "f_s": 1.0, "in_contact": False}, None)
    con.on_params(5.0, {"model_id": 1, "terms": ["mass", "damping", "stiffness", "coulomb"],
                        "theta": [0.4, 5, 500, 0.8], "stderr": [-1, -1, -1, -1], "valid": True, "reason": "",
                        "cond": 1.0, "n_samples": 10, "window": 1500, "identified": [True] * 4})
    run(40)  # one snapshot carries them to the pump
    assert wait_until(lambda: con.diagnosis_data() is not None and len(con.diagnosis_data()[0]) == 200, 5.0)
    t, x, f, specs = con.diagnosis_data()
    assert t[0] == 0.0 and f == [1.0] * 200 and specs == ["mass", "damping", "stiffness", "coulomb"]
    con.on_diagnosis({"rms_error_N": float("nan"), "candidates": []})
    run(40)  # delivered with the next snapshot
    assert wait_until(lambda: (con.state().get("diagnosis") or {}).get("seq") == 1, 5.0)
    assert con.state()["diagnosis"]["rms_error_N"] is None  # no nan in the page's JSON
    assert _req(con, "GET", "/api/state")[0].status == 200
