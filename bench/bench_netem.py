"""netem: delivered minus configured delay at 1 kHz, 30 s delay next to zero delay, same run; memory.

One ``teleop netem`` process, configured ``m2s.cmd.delay_s = 30`` and
``s2m.state.delay_s = 0`` (every other channel 0). The bench opens both
sides itself: on the master side it publishes ``cmd`` at 1 kHz and listens
for ``state``; on the slave side it publishes ``state`` at 1 kHz and listens
for ``cmd``. Every message carries its send time (``t``, the bench's
monotonic clock; sender and receiver are one process, so no clock offset).
Both streams cross the same netem process at the same time: the zero-delay
``state`` stream is the reference for what the 30 s ``cmd`` stream adds.

Error = receive time - send time - configured delay, over the window where
both streams are delivered (after the first 30 s). netem's resident memory
(VmRSS) is sampled every second: it grows while the 30 s pipe fills and must
then stay flat (bounded by delay x rate).

    .venv/bin/python bench/bench_netem.py [--delay 30] [--measure 30]
"""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np

from _nodes import Node, emit, free_ports, machine, workdir


def rss_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def main() -> None:
    import zenoh

    from common import wire
    from common.shell import runtime as rt
    from common.shell.zenoh_session import make_config, publisher

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--delay", type=float, default=30.0)
    ap.add_argument("--measure", type=float, default=30.0, help="seconds measured after the pipe is full")
    ap.add_argument("--rate", type=float, default=1000.0)
    a = ap.parse_args()
    emit({"bench": "netem", "scenario": "machine", **machine()})
    wd = workdir("netem")
    pm, ps = free_ports(2)
    ep_m, ep_s = f"tcp/127.0.0.1:{pm}", f"tcp/127.0.0.1:{ps}"
    robot = "nb"
    got = {"cmd": [], "state": []}
    rss: list[tuple[float, int]] = []
    with zenoh.open(make_config(listen=[ep_s])) as slave_side:
        slave_side.declare_subscriber(wire.key(robot, "cmd"),
                                      lambda s: got["cmd"].append((time.monotonic(), s.payload.to_bytes())))
        netem = Node("netem", ["--robot", robot, "--master-listen", ep_m, "--slave-connect", ep_s, "--status-every",
                               "0", "--set", f"m2s.cmd.delay_s={a.delay}", "--set", "s2m.state.delay_s=0"], wd)
        try:
            t_start = time.monotonic()
            while not netem.running():
                time.sleep(0.1)
                if time.monotonic() - t_start > 30:
                    raise RuntimeError(netem.log_path.read_text())
            with zenoh.open(make_config(connect=[ep_m])) as master_side:
                master_side.declare_subscriber(wire.key(robot, "state"),
                                               lambda s: got["state"].append((time.monotonic(), s.payload.to_bytes())))
                pub_cmd = publisher(master_side, wire.key(robot, "cmd"), channel="cmd")
                pub_state = publisher(slave_side, wire.key(robot, "state"), channel="state")
                time.sleep(2.0)
                rss0 = rss_kb(netem.proc.pid)
                stop = threading.Event()

                def sample_rss():
                    while not stop.wait(1.0):
                        v = rss_kb(netem.proc.pid)
                        if v is not None:
                            rss.append((time.monotonic(), v))
                threading.Thread(target=sample_rss, daemon=True).start()
                loop = rt.PeriodicLoop(1.0 / a.rate)
                loop.start()
                t0 = time.monotonic()
                k = 0
                total = a.delay + a.measure
                state_fields = dict(x_s=0.0, xd_s=0.0, f_s=0.0, motor_N=0.0, cmd_seq=-1, cmd_age_s=0.0,
                                    in_contact=False, contact_position_m=None, watchdog="ok", limits=0)
                while time.monotonic() - t0 < total:
                    loop.wait()
                    now = time.monotonic()
                    pub_cmd.put(wire.encode("cmd", seq=k, t=now, x_m=0.0, xd_m=0.0))
                    pub_state.put(wire.encode("state", seq=k, t=time.monotonic(), **state_fields))
                    k += 1
                t_end_send = time.monotonic()
                time.sleep(0.5)
                stop.set()
                sender = loop.summary()
        finally:
            stats = netem.stop()
            netem.kill()
    window0 = t0 + a.delay + 1.0  # both streams delivering
    for chan, configured in (("cmd", a.delay), ("state", 0.0)):
        rows = [(t_rx, wire.decode(b, chan)) for t_rx, b in got[chan]]
        err = np.array([t_rx - m["t"] - configured for t_rx, m in rows if window0 <= t_rx <= t_end_send])
        e_ms = err * 1e3
        emit({"bench": "netem", "path": f"{chan}_delay_{configured:g}s", "n": int(len(err)),
              "received": len(rows), "sent": k,
              "p50_ms": round(float(np.percentile(e_ms, 50)), 4), "p99_ms": round(float(np.percentile(e_ms, 99)), 4),
              "p999_ms": round(float(np.percentile(e_ms, 99.9)), 4), "max_ms": round(float(e_ms.max()), 4),
              "min_ms": round(float(e_ms.min()), 4)})
    full = [v for t, v in rss if t >= t0 + a.delay]
    filling = [v for t, v in rss if t < t0 + a.delay]
    held = stats.get("shapers", {}).get("m2s.cmd", {}).get("max_held")
    emit({"bench": "netem", "path": "memory", "rss_kb_before": rss0,
          "rss_kb_at_full": full[0] if full else None, "rss_kb_max": max(v for _, v in rss) if rss else None,
          "rss_kb_last": full[-1] if full else None,
          "rss_growth_while_full_kb": (max(full) - min(full)) if full else None,
          "max_held": held, "bytes_per_held": round(1024 * (full[0] - rss0) / held, 1) if full and held else None,
          "rss_kb_samples_filling": filling[::5]})
    emit({"bench": "netem", "path": "sender_loop", **{k_: sender[k_] for k_ in ("p50_ms", "p99_ms", "max_ms",
                                                                               "missed")}})
    emit({"bench": "netem", "path": "netem_forward_lateness", **(stats.get("forward_lateness") or {}),
          "cpu_s": stats.get("cpu_s")})


if __name__ == "__main__":
    main()
