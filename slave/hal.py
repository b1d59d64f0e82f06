"""Hardware abstraction for the slave: one protocol, several back-ends.

Modelled on ros2_control's ``hardware_interface``: the servo loop owns the
hardware, calls :meth:`read` then :meth:`write` once per period, and the
hardware has explicit lifecycle states. The motor is energised only while
ACTIVE; :meth:`write` is refused in any other state. Back-ends:

* ``slave.simulated.SimulatedHardware`` (default): arm, motor, encoder, force
  sensor, environment object and camera in simulation;
* a real driver implements the same five methods (see README, "Dropping in a
  real driver").

Time is an argument: the loop passes its clock (monotonic seconds in a node,
virtual seconds in ``teleop sim``) so simulated hardware can advance its
physics to exactly that instant and a real driver can timestamp its samples.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable


class Lifecycle(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"      # configured, motor off / brakes on
    ACTIVE = "active"          # motor energised
    FINALIZED = "finalized"


@dataclass(frozen=True)
class SensorReading:
    t_s: float          # time of the sample (the loop's clock)
    position_m: float   # encoder position along the contact axis (m, +x into the environment)
    force_N: float      # raw force-sensor reading (N, + when pushing); not tared


@dataclass(frozen=True)
class CameraFrame:
    t_s: float
    image_bgr: object   # numpy uint8 array HxWx3
    position_m: float   # arm position at the capture instant (for time-matched overlays)


@runtime_checkable
class Hardware(Protocol):
    """What the servo loop needs from a 1-DOF arm with a force sensor and camera."""

    state: Lifecycle

    def configure(self) -> None: ...
    def activate(self) -> None: ...
    def deactivate(self) -> None: ...
    def read(self, t_s: float) -> SensorReading: ...
    def write(self, t_s: float, motor_N: float) -> None: ...
    def capture(self, t_s: float) -> CameraFrame | None: ...
    def close(self) -> None: ...


@dataclass(frozen=True)
class SimulatorView:
    """What a *simulated* back-end can show beyond its sensors, for recordings and the camera.

    Built by the composition root (``common.app.build.hardware_from``) for a back-end that has a world to look
    at; ``None`` for a real driver. The node never asks which back-end it runs: it records the truth when a
    view is given and renders camera frames from it.
    """

    truth_sample: Callable[[], tuple[float, float]]          # () -> (true arm position m, true contact force N)
    scene_sample: Callable[[], tuple[float, float, float]]   # () -> (arm m, block m, block rest position m)
    nominal: Callable[[], dict[str, float]]                  # () -> the environment's true parameters by name


class HardwareStateError(RuntimeError):
    pass


class LifecycleMixin:
    """Lifecycle bookkeeping shared by back-ends."""

    state: Lifecycle = Lifecycle.UNCONFIGURED

    def configure(self) -> None:
        if self.state not in (Lifecycle.UNCONFIGURED, Lifecycle.INACTIVE):
            raise HardwareStateError(f"configure() in state {self.state.value}")
        self.state = Lifecycle.INACTIVE

    def activate(self) -> None:
        if self.state is not Lifecycle.INACTIVE:
            raise HardwareStateError(f"activate() needs state inactive, not {self.state.value}")
        self.state = Lifecycle.ACTIVE

    def deactivate(self) -> None:
        if self.state is Lifecycle.ACTIVE:
            self.state = Lifecycle.INACTIVE

    def close(self) -> None:
        self.deactivate()
        self.state = Lifecycle.FINALIZED

    def _require_active(self) -> None:
        if self.state is not Lifecycle.ACTIVE:
            raise HardwareStateError(f"write() refused: hardware is {self.state.value}, not active")

    def __enter__(self):
        if self.state is Lifecycle.UNCONFIGURED:
            self.configure()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __copy__(self):  # one owner: hardware is never copied
        raise TypeError("hardware has one owner and cannot be copied")

    __deepcopy__ = lambda self, memo: self.__copy__()  # noqa: E731


class DriveWatchdogMixin(LifecycleMixin):
    """The drive a back-end simulates: the last motor command holds until ``arm.drive_timeout_s`` after it was
    written; past that the torque goes off and a viscous brake engages (:meth:`_brake_force`). Shared by every
    simulated back-end, so they all trip, count and release the brake the same way; a real driver's drive does this
    in its own firmware."""

    def _init_drive(self, arm) -> None:
        self._arm = arm
        self._motor = 0.0
        self._t_write: float | None = None  # when the servo last wrote a motor command
        self.braked = False                  # the drive's watchdog tripped: torque off, brake on
        self.drive_trips = 0

    def _trip(self) -> None:
        if not self.braked:
            self.braked = True
            self.drive_trips += 1

    def _brake_force(self, v_m_s: float) -> float:
        """The brake's force at velocity ``v_m_s``: viscous (``brake_Ns_m``), limited to ``brake_force_N``."""
        a = self._arm
        fb = -a.brake_Ns_m * v_m_s
        return a.brake_force_N if fb > a.brake_force_N else (-a.brake_force_N if fb < -a.brake_force_N else fb)

    def write(self, t_s: float, motor_N: float) -> None:
        self._require_active()
        if not math.isfinite(motor_N):
            raise ValueError(f"motor force must be finite, got {motor_N}")
        self._motor = motor_N
        self._t_write = t_s
        self.braked = False

    def deactivate(self) -> None:
        self._motor = 0.0
        self._t_write = None
        super().deactivate()
