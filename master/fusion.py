"""Graphics–image fusion on the master: vision corrections and overlays (sections 3.1, 4.1).

One :class:`MasterVision` per master, fed by the lock-step simulator or the
master node (time is an argument):

* every local period, :meth:`record` remembers what the virtual model showed;
* each state message, :meth:`on_state` maps the slave's clock onto the master
  instant it answers (sequence number echo, no clock sync);
* each camera frame, :meth:`on_frame` decodes and checks it (bad frames are
  dropped and counted), localises the block and the arm in it, gives the
  virtual environment its initial position from the image before the first
  contact (the force step refines it afterwards), draws the two overlays —
  the live model over the delayed frame (what the operator sees) and the model
  as predicted for the frame's capture time (the geometric error itself) — and
  measures that error in pixels and metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .vision import CalibrationTarget, FrameIntake, PredictionHistory, SlaveClockMap, fuse, overlay_error
from .virtual_model import VirtualModel


@dataclass
class OverlayResult:
    t_s: float                 # master time the frame arrived
    capture_t_s: float         # slave clock
    capture_master_t_s: float | None  # the master instant the capture answers
    image_bgr: np.ndarray      # the frame with both overlays
    error: dict                # overlay_error(): arm/block px and m, virtual − real
    corrected: bool            # had the master applied a geometric correction when it predicted this frame?


@dataclass
class MasterVision:
    vm: VirtualModel
    frame_shape: tuple[int, int] = (480, 640)
    max_age_s: float = 2.0
    target: CalibrationTarget = field(default_factory=CalibrationTarget)  # a grid target: a homography
    intake: FrameIntake = field(init=False)
    history: PredictionHistory = field(init=False)
    clock: SlaveClockMap = field(default_factory=SlaveClockMap)
    slave_now_s: float | None = None
    first_correction_t_s: float | None = None  # master time of the first geometric correction
    vision_updates: int = 0

    def __post_init__(self):
        self.intake = FrameIntake(expected_shape=self.frame_shape, max_age_s=self.max_age_s, target=self.target)
        self.history = PredictionHistory(horizon_s=max(120.0, 4 * self.max_age_s))

    def _block_shown_m(self) -> float:
        vm = self.vm
        return vm.physics.x_b + vm.geo.offset_m

    def record(self, t_s: float) -> None:
        vm = self.vm
        self.history.record(t_s, vm.x_v, self._block_shown_m())
        if self.first_correction_t_s is None and (vm.contact_updates or self.vision_updates or vm.geo.samples):
            self.first_correction_t_s = t_s

    def set_horizon(self, horizon_s: float) -> None:
        """Frames come back one round trip late: keep predictions for longer than that (memory: this x 200 Hz)."""
        self.history.horizon_s = max(float(horizon_s), 4 * self.max_age_s)

    def on_state(self, msg: dict, t_answer_s: float | None) -> None:
        self.slave_now_s = float(msg["t"])
        if t_answer_s is not None:
            self.clock.observe(float(msg["t"]), t_answer_s)

    def on_frame(self, t_s: float, msg: dict, slave_in_contact: bool) -> OverlayResult | None:
        vf = self.intake.offer(msg["jpeg"], float(msg["capture_t"]), slave_now_s=self.slave_now_s,
                               x_s_m=msg.get("x_s"), in_contact=slave_in_contact)
        if vf is None:
            return None
        vm = self.vm
        loc = self.intake.localiser
        if loc.ready and vm.contact_updates == 0 and vm.uses_geometry:
            est = loc.estimate_m
            if est is not None and vm.on_vision_position(est):
                self.vision_updates += 1
        t_cap = self.clock.to_master(vf.capture_t_s)
        pred = self.history.at(t_cap) if t_cap is not None else None
        img = fuse(vf.image_bgr, vf.calibration, live=(vm.x_v, self._block_shown_m()), predicted=pred,
                   rest_m=vm.env_rest_m)
        err = overlay_error(vf.image_bgr, vf.calibration, *(pred or (None, None)), arm_real_m=vf.arm_m,
                            block_real_m=vf.block_m)
        corrected = (t_cap is not None and self.first_correction_t_s is not None and t_cap >= self.first_correction_t_s)
        return OverlayResult(t_s, vf.capture_t_s, t_cap, img, err, corrected)


def summarise(results: list[OverlayResult], t_after_s: float) -> dict:
    """overlay_error_px and vision_position_error_m before/after correction (RMS over frames).

    *before*: frames predicted before any geometric correction; *after*: frames
    whose capture answers a master instant after ``t_after_s`` (the warm-up end).
    Each RMS pools the arm-tip and block-edge errors.
    """

    def rms(vals):
        v = [x for x in vals if x is not None and math.isfinite(x)]
        return float(math.sqrt(sum(x * x for x in v) / len(v))) if v else None

    before = [r for r in results if r.capture_master_t_s is not None and not r.corrected]
    after = [r for r in results if r.capture_master_t_s is not None and r.capture_master_t_s >= t_after_s]
    out_px, out_m = {}, {}
    for label, rs in (("before", before), ("after", after)):
        out_px[label] = rms([r.error[k] for r in rs for k in ("arm_px", "block_px")])
        out_m[label] = rms([r.error[k] for r in rs for k in ("arm_m", "block_m")])
        out_px[f"{label}_frames"] = len(rs)
    return {"overlay_error_px": out_px, "vision_position_error_m": out_m}
