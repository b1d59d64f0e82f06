"""Simulated slave hardware: DC motor arm, encoder, force sensor, environment.

Implements :class:`slave.hal.Hardware`. The environment's true model (base
terms plus any *hidden effect* chosen by the scenario) and its rest position
are known only here; the master never sees them (``truth()`` is for metrics).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.physics import ArmEnvironmentPhysics, ArmParams
from common.terms import Model

from .hal import CameraFrame, DriveWatchdogMixin, Lifecycle, SensorReading


@dataclass
class SensorParams:
    encoder_resolution_m: float = 1e-6   # one encoder count
    force_noise_N: float = 0.05          # white noise std of the force sensor
    force_bias_N: float = 0.2            # constant offset (the slave tares it in free motion)
    force_range_N: float = 100.0         # the sensor saturates here
    outlier_rate: float = 0.0            # probability per sample of a spike (EMI, cable)
    outlier_N: float = 20.0              # size of such a spike

    def validate(self, where: str = "sensors") -> None:
        if self.encoder_resolution_m < 0 or self.force_noise_N < 0:
            raise ValueError(f"{where}: encoder_resolution_m and force_noise_N must be >= 0")
        if self.force_range_N <= 0 or not (0.0 <= self.outlier_rate <= 1.0):
            raise ValueError(f"{where}: force_range_N must be > 0 and outlier_rate in [0, 1]")


class SimulatedHardware(DriveWatchdogMixin):
    """Arm + motor + sensors + environment in simulation, advanced to the time asked."""

    def __init__(self, arm: ArmParams, sensors: SensorParams, env_model: Model, env_theta, rest_position_m: float,
                 *, seed: int = 0, x0_m: float = 0.0, dt_sub_s: float = 2.5e-4, camera=None):
        arm.validate()
        sensors.validate()
        self.sensors = sensors
        self.physics = ArmEnvironmentPhysics(arm, env_model, env_theta, rest_position_m, x0_m=x0_m, dt_sub_s=dt_sub_s)
        self._rng = np.random.default_rng(seed)
        self._noise = self._rng.standard_normal(4096).tolist()
        self._noise_i = 0
        self._t: float | None = None
        self._init_drive(arm)
        self.camera = camera
        self.state = Lifecycle.UNCONFIGURED

    def truth(self) -> dict[str, float]:
        p = self.physics
        return p.model.by_name(p.theta)

    def read(self, t_s: float) -> SensorReading:
        if self._t is None:
            self._t = t_s
        dt = t_s - self._t
        if dt > 0:
            if self.state is not Lifecycle.ACTIVE or self._t_write is None:
                self.physics.advance(dt, 0.0)
            else:
                self._advance_driven(t_s)
            self._t = t_s
        p = self.physics
        s = self.sensors
        q = s.encoder_resolution_m
        x = round(p.x_a / q) * q if q > 0 else p.x_a
        i = self._noise_i
        if i >= len(self._noise):
            self._noise = self._rng.standard_normal(4096).tolist()
            i = 0
        self._noise_i = i + 1
        f = p.contact_force_N + s.force_bias_N + s.force_noise_N * self._noise[i]
        if s.outlier_rate and self._rng.random() < s.outlier_rate:
            f += s.outlier_N if self._rng.random() < 0.5 else -s.outlier_N
        r = s.force_range_N
        f = r if f > r else (-r if f < -r else f)
        return SensorReading(t_s, x, f)

    def _advance_driven(self, t_s: float) -> None:
        """Advance to t_s with the last motor command, as a drive with its own watchdog applies it.

        The command holds until ``drive_timeout_s`` after it was written; past that (the servo process stalled
        or died) the drive switches the torque off and the holding brake engages: a viscous brake, limited to
        ``brake_force_N``, applied in 1 ms steps. Without it a stalled servo would leave the arm pushed by its
        last command for as long as the stall lasts (38 mm in a 0.4 s stall at 0.09 m/s: tests/nodes/test_faults.py).
        """
        a = self._arm
        t_off = self._t_write + a.drive_timeout_s
        t0 = self._t
        if t_s <= t_off:
            self.physics.advance(t_s - t0, self._motor)
            return
        if t_off > t0:
            self.physics.advance(t_off - t0, self._motor)
            t0 = t_off
        self._trip()
        p = self.physics
        while t0 < t_s - 1e-12:
            h = min(1e-3, t_s - t0)
            p.advance(h, self._brake_force(p.v_a))
            t0 += h

    def capture(self, t_s: float) -> CameraFrame | None:
        if self.camera is None:
            return None
        return self.camera.render(t_s, self.physics)
