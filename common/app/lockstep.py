"""`teleop sim`: master, link and slave in lock-step virtual time.

Deterministic for a seed and faster than real time. The same decision cores
that the networked nodes run (``MasterController``, ``SlaveController``) are
fed here by a loop that owns virtual time; messages are encoded with the wire
schema and pass through the netem shaper core (a constant delay each way by
default), exactly the bytes a network would carry.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from common import wire
from common.app import build
from common.app.scenario import Scenario, ScenarioError
from master import series as master_series
from master.fusion import MasterVision
from master.series import MASTER_COLUMNS
from slave import series as slave_series
from slave.camera import encode_jpeg
from slave.series import SLAVE_COLUMNS

@dataclass
class FrameRecord:
    t_s: float
    capture_t_s: float
    capture_master_t_s: float | None
    error: dict
    corrected: bool
    jpeg: bytes | None  # the overlaid frame, kept for every camera.record_every-th frame


@dataclass
class SimResult:
    scenario: Scenario
    master: dict[str, np.ndarray]
    slave: dict[str, np.ndarray]
    sent_t: np.ndarray            # t_sent of command k at index k
    params_log: list[tuple[float, dict]]  # (master receive time, params message)
    truth: dict[str, float]
    final_params: dict[str, float] | None
    final_params_valid: bool
    wall_s: float
    stats: dict
    frames: list[FrameRecord]
    vision: dict


def run(sc: Scenario, *, progress=None, eq1_sign: float = -1.0) -> SimResult:
    dt = sc.dt_s
    n = int(round(sc.duration_s / dt))
    if sc.link.max_round_trip_s < 2.0 * sc.link.delay_s + 10.0:
        # lock-step: the delay is known exactly, so the master's tables hold the round trip whatever is configured
        sc = dataclasses.replace(sc, link=dataclasses.replace(sc.link, max_round_trip_s=2.0 * sc.link.delay_s + 10.0))
    backend = build.hardware_from(sc)
    hw, view = backend.hw, backend.view
    slave = build.slave_from(sc)
    master, operator = build.master_from(sc)
    if eq1_sign != -1.0:
        master.vm.geo.sign = eq1_sign
    m2s, s2m = build.link_from(sc)
    state_every = max(1, int(round(1.0 / (sc.link.state_rate_hz * dt))))
    rejects = wire.RejectCounter()

    cam = vision = None
    frames: list[FrameRecord] = []
    frame_seq = 0
    if sc.camera.enabled:
        if view is None:
            raise ScenarioError("camera.enabled: the camera needs a simulated back-end's view of its world")
        cam = build.camera_factory(sc)()    # the back-end's camera
        shape, target = build.master_view(sc)  # what the master expects of it: frame size, calibration target
        vision = MasterVision(master.vm, frame_shape=shape, target=target)
        vision.set_horizon(4 * sc.link.delay_s + 10.0)
    mcols = {c: np.zeros(n) for c in MASTER_COLUMNS}
    scols = {c: np.zeros(n) for c in SLAVE_COLUMNS}
    sent_t: list[float] = []
    params_log: list[tuple[float, dict]] = []
    state_seq = 0
    params_seq = 0
    f_felt = 0.0
    hw.configure()
    hw.activate()
    wall0 = time.perf_counter()
    next_progress = 0
    encode, decode = wire.encode, wire.decode
    mc = sc.model_change
    change_at = int(round(mc.at_s / dt)) if mc.add_effects else -1
    model_seq = 0
    model_changes: list[tuple[float, list[str]]] = []
    for i in range(n):
        t = i * dt
        if i == change_at:
            fields = master.change_model(list(slave.model.specs) + list(mc.add_effects))
            m2s.offer(t, ("model", encode("model", seq=model_seq, t=t, **fields)))
            model_seq += 1
            model_changes.append((t, fields["terms"]))
        # ---------------- master side ----------------
        for payload in s2m.pop_due(t):
            kind = payload[0]
            try:
                msg = decode(payload[1], kind)
            except wire.WireError as e:  # pragma: no cover - the sim only sends valid messages
                rejects.record(kind, e, t)
                continue
            if kind == "state":
                master.on_state(t, msg)
                if vision is not None:
                    vision.on_state(msg, master.last_answer_t)
            elif kind == "frame":
                res = vision.on_frame(t, msg, master.slave_in_contact)
                if res is not None:
                    keep = len(frames) % sc.camera.record_every == 0
                    frames.append(FrameRecord(t, res.capture_t_s, res.capture_master_t_s, res.error, res.corrected,
                                              encode_jpeg(res.image_bgr, sc.camera.quality) if keep else None))
            else:
                master.on_params(t, msg)
                params_log.append((t, msg))
        x_m, xd_m = operator.step(t, f_felt)
        f_felt, cmd = master.step(t, x_m, xd_m)
        if cmd is not None:
            sent_t.append(t)
            m2s.offer(t, ("cmd", encode("cmd", t=t, **cmd)))
        if vision is not None:
            vision.record(t + dt)
        for c, v in zip(MASTER_COLUMNS, master_series.row(t, x_m, xd_m, f_felt, master, operator.target_N)):
            mcols[c][i] = v
        # ---------------- slave side ----------------
        for payload in m2s.pop_due(t):
            msg = decode(payload[1], payload[0])
            if payload[0] == "cmd":
                slave.on_command(t, msg)
            else:
                slave.on_model(t, msg)
        reading = hw.read(t)
        motor = slave.step(t, reading)
        hw.write(t, motor)
        st = slave.state_fields(t)
        for c, v in zip(SLAVE_COLUMNS, slave_series.row(t, slave, reading.position_m, motor, *view.truth_sample())
                        if view is not None else slave_series.row(t, slave, reading.position_m, motor)):
            scols[c][i] = v
        if i % state_every == 0:
            s2m.offer(t, ("state", encode("state", seq=state_seq, t=t, **st)))
            state_seq += 1
        if cam is not None and cam.due(t):
            img = cam.render_image(t, *view.scene_sample())
            jpeg = encode_jpeg(img, sc.camera.quality)
            s2m.offer(t, ("frame", encode("frame", seq=frame_seq, t=t, jpeg=jpeg, width=img.shape[1],
                                          height=img.shape[0], quality=sc.camera.quality, capture_t=t,
                                          x_s=reading.position_m, f_s=st["f_s"])), len(jpeg))
            frame_seq += 1
        pf = slave.params_fields(t)
        if pf is not None:
            s2m.offer(t, ("params", encode("params", seq=params_seq, t=t, **pf)))
            params_seq += 1
        if progress is not None and i >= next_progress:
            progress(t, sc.duration_s)
            next_progress += int(round(1.0 / dt))
    wall = time.perf_counter() - wall0
    final = slave.final_params()
    final_params = None
    valid = False
    if final is not None:
        final_params = {n_: v for n_, v in zip(slave.model.param_names, final["theta"])}
        valid = bool(final["valid"])
    stats = dict(
        commands_sent=len(sent_t), states_sent=state_seq, params_sent=params_seq,
        stale_commands=slave.stale_commands, watchdog_trips=slave.watchdog_trips,
        contact_episodes=slave.contact.episodes, sals_samples=slave.sals_samples,
        spurious_contacts=slave.contact.spurious, force_outliers=slave.outliers, force_saturated=slave.saturated,
        sensor_faults=slave.sensor_faults,
        master_params_used=master.vm.params_updates, master_params_rejected=master.params_rejected,
        contact_updates=master.vm.contact_updates, rejected_messages=rejects.total,
        m2s=dict(m2s.stats) if isinstance(m2s.stats, dict) else _stats_dict(m2s.stats),
        s2m=dict(s2m.stats) if isinstance(s2m.stats, dict) else _stats_dict(s2m.stats),
        sals_reason=slave.sals.reason or "",
        model_changes=model_changes, final_model=list(slave.model.specs),
        haptic=master.haptic.summary(), master_refusals=master.link.refused_states,
    )
    vinfo = {}
    if vision is not None:
        vinfo = dict(frames_sent=frame_seq, frames_ok=vision.intake.frames_ok, frames_dropped=dict(vision.intake.dropped),
                     vision_estimate_m=vision.intake.estimate_m, vision_updates=vision.vision_updates,
                     first_correction_t_s=vision.first_correction_t_s)
    return SimResult(sc, mcols, scols, np.asarray(sent_t), params_log, view.nominal() if view is not None else {},
                     final_params, valid, wall, stats,
                     frames, vinfo)


def _stats_dict(s) -> dict:
    try:
        return dataclasses.asdict(s)
    except TypeError:
        return {k: getattr(s, k) for k in dir(s) if not k.startswith("_") and isinstance(getattr(s, k), (int, float))}
