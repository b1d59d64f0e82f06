"""The haptic safety layer: what the operator's device may push on the hand.

The mirror of the slave's limits (``common.control.ServoLaw``: workspace clamp,
rate limit, force limit): whatever the virtual model (eq. 11) or the measured
force (``direct`` mode) says, the force sent to the operator's haptic device is

1. **finite** — a NaN or an infinity (a virtual model blown up by hostile
   parameters, an overflow) is replaced by zero force, counted in
   ``nonfinite`` and flagged (``flag``) until the force is finite again;
2. **within ±max_force_N** — the device's continuous force, counted in
   ``clamped`` while the limit holds;
3. **rate limited to max_rate_N_s** — a step from a hostile message (a contact
   position moved under the hand, a stiffness of 1e7 N/m) reaches the hand as
   a ramp the operator can react to, not as a blow; counted in
   ``rate_limited``.

Default sizes (README, docs/reliability.md). ``max_force_N = 12``: the
continuous force of the stronger desktop haptic devices (Force Dimension
omega.3: 12 N continuous; Novint Falcon: about 9 N; 3D Systems Phantom
Premium 1.5: 8.5 N continuous); weaker devices (3D Systems Touch: 3.3 N peak)
must set ``--max-feedback-force`` lower. 12 N also sits above the paper's
experiment (section 4.2: the operator presses to at most 10 N and probes
around it; peak reflected force 11.34 N in ``teleop sim --scenario paper``),
so the layer does not cut a legitimate run of the paper in ``full`` mode
(``direct`` mode, which reflects the delayed measured force, overshoots to
28.6 N and is cut to 12 N). ``max_rate_N_s = 12000``: full scale in one
1 kHz period, so at its default the rate limit only stops steps larger than
the device's range (a reversal from −12 to +12 N) and the ramp out of a NaN.
It is not lower by default because the paper's own virtual model steps the
reflected force by up to 11.3 N in one period at a virtual contact onset
(the impact of the virtual arm on the virtual object, measured in
``teleop sim --scenario paper``): a 1000 N/s default would change what the
paper's operator feels (force_rms_error_N 0.248 -> 0.194 N, measured). A
device that needs smoother force sets ``--max-feedback-rate``.

Plain code: :meth:`step` takes the time as an argument; no clock, no I/O.
"""

from __future__ import annotations

import math

DEFAULT_MAX_FORCE_N = 12.0
DEFAULT_MAX_RATE_N_S = 12000.0


class HapticLimit:
    """Force limit, force-rate limit and NaN guard for the operator's device."""

    def __init__(self, max_force_N: float = DEFAULT_MAX_FORCE_N, max_rate_N_s: float = DEFAULT_MAX_RATE_N_S,
                 dt_s: float = 0.001):
        if not (math.isfinite(max_force_N) and max_force_N > 0):
            raise ValueError(f"max feedback force must be a finite number > 0 N, got {max_force_N!r}")
        if not (max_rate_N_s > 0) or math.isnan(max_rate_N_s):
            raise ValueError(f"max feedback force rate must be > 0 N/s, got {max_rate_N_s!r}")
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"dt_s must be > 0, got {dt_s!r}")
        self.max_force_N = float(max_force_N)
        self.max_rate_N_s = float(max_rate_N_s)
        self.dt = float(dt_s)
        self.out_N = 0.0
        self._last_t: float | None = None
        self.nonfinite = 0      # periods whose input force was nan or inf (zero force sent instead)
        self.clamped = 0        # periods limited to ±max_force_N
        self.rate_limited = 0   # periods whose change was cut to max_rate_N_s
        self.peak_in_N = 0.0    # largest finite |input| seen
        self.peak_out_N = 0.0   # largest |force| sent to the device
        self.flag = ""          # one line while the input is not finite, else empty

    def step(self, t_s: float, force_N: float) -> float:
        """The force to send to the device at ``t_s`` for the method's force ``force_N``."""
        last = self._last_t
        # the period since the last call: a loop that stalled may change the force by more; a clock going back not
        dt = self.dt if last is None else t_s - last
        if not dt >= 0.0:
            dt = 0.0
        self._last_t = t_s
        f = force_N
        if not math.isfinite(f):
            self.nonfinite += 1
            self.flag = "FEEDBACK FORCE NOT FINITE: zero force sent to the haptic device"
            f = 0.0
        else:
            self.flag = ""
            a = abs(f)
            if a > self.peak_in_N:
                self.peak_in_N = a
            lim = self.max_force_N
            if f > lim:
                f = lim
                self.clamped += 1
            elif f < -lim:
                f = -lim
                self.clamped += 1
        step = self.max_rate_N_s * dt
        d = f - self.out_N
        if d > step:
            f = self.out_N + step
            self.rate_limited += 1
        elif d < -step:
            f = self.out_N - step
            self.rate_limited += 1
        self.out_N = f
        if abs(f) > self.peak_out_N:
            self.peak_out_N = abs(f)
        return f

    def summary(self) -> dict:
        return {"max_force_N": self.max_force_N, "max_rate_N_s": self.max_rate_N_s, "nonfinite": self.nonfinite,
                "clamped": self.clamped, "rate_limited": self.rate_limited, "peak_in_N": self.peak_in_N,
                "peak_out_N": self.peak_out_N}
