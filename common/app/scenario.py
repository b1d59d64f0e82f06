"""Scenarios: everything a run needs, from a TOML file shipped in the package.

A scenario names the link delay and rates, the slave's hardware and true
environment (with any *hidden effect*), what the master believes a priori, the
slave's servo, contact and SALS settings, and the simulated operator's script.
``extends = "paper"`` starts from another scenario and overrides it.

Strict: an unknown key or an impossible value is refused with one line that
names the key (:class:`ScenarioError`; the CLI exits with status 2).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from master.operator import OperatorParams
from master.virtual_model import CORRECTIONS
from slave.contact import ContactParams
from slave.servo import SalsParams
from slave.simulated import SensorParams

from common.control import ServoParams
from common.physics import ArmParams
from common.terms import BASE_TERMS, Model

HIDDEN_EFFECTS = ("coulomb", "hunt_crossley", "cubic_stiffness", "quadratic_damping")
MAX_DURATION_S = 86400.0
MIN_RATE_HZ = 0.1
MAX_BUFFER_S = 600.0  # the longest contact-detector span (its buffers hold span / dt samples)
HARDWARE_BACKENDS = ("mujoco", "simulated")  # common.app.build.BACKENDS' names (tests/core/test_hostile_core.py)
MAX_SALS_WINDOW = 600_000
_PHYSICS_SUBSTEP_S = 5e-4  # the sub-step of the master's virtual arm (master/virtual_model.py), the longer of the two


class ScenarioError(ValueError):
    """A scenario file or override is invalid; the message names the key."""


@dataclass
class LinkParams:
    delay_s: float = 15.0        # one way, each direction
    cmd_rate_hz: float = 100.0   # master -> slave commands
    state_rate_hz: float = 100.0  # slave -> master state
    # the longest round trip the master can answer: its tables of commands sent, of the virtual model's history
    # and of the prediction history for the camera overlay hold this many seconds (memory = this x their rates)
    max_round_trip_s: float = 200.0


@dataclass
class EnvironmentParams:
    """The true environment (known to the simulator only)."""

    rest_position_m: float = 0.05
    mass_kg: float = 0.4
    damping_Ns_m: float = 5.0
    stiffness_N_m: float = 500.0
    hidden: list[str] = field(default_factory=list)
    coulomb_N: float = 0.8
    hunt_crossley_n: float = 1.5
    hunt_crossley_k: float = 4000.0     # N/m^n
    hunt_crossley_lambda: float = 2500.0  # N·s/m^(n+1)
    cubic_stiffness_k3: float = 5.0e5   # N/m³
    quadratic_damping_c2: float = 2500.0  # N·s²/m²


@dataclass
class AprioriParams:
    """The master's a-priori model of the environment, deliberately wrong."""

    rest_position_m: float = 0.06
    mass_kg: float = 0.2
    damping_Ns_m: float = 10.0
    stiffness_N_m: float = 300.0
    arm_load_N: float = 0.0


@dataclass
class ModelChange:
    """Live path of the diagnosis: the master adds effects to the running model."""

    add_effects: list[str] = field(default_factory=list)  # term specs, e.g. ["coulomb"]
    at_s: float = 0.0                                      # master time of the change


@dataclass
class CameraParams:
    enabled: bool = False
    fps: float = 10.0          # frames per second in teleop sim (the slave node's rate is its --frames HZ)
    quality: int = 80          # JPEG quality
    record_every: int = 5      # keep every n-th overlaid frame in the run's recording
    width: int = 0             # frame size (px); 0: the back-end's default (simulated 640x480, mujoco 320x240)
    height: int = 0


@dataclass
class SlaveSection:
    watchdog_s: float = 0.1


@dataclass
class MasterSection:
    """The master's haptic safety layer (master/haptic_limit.py): what the operator's device may push."""

    max_feedback_force_N: float = 12.0      # the device's continuous force (omega.3 class); see master/haptic_limit.py
    max_feedback_rate_N_s: float = 12000.0  # full scale in one 1 kHz period


@dataclass
class RealtimeSection:
    """The nodes' real-time scheduling (``--realtime``, common.shell.realtime); the flags override it."""
    enabled: bool = False
    priority: int = 80
    cpu: int = -1  # the loop's CPU; -1: any


@dataclass
class HardwareSection:
    """Which HAL back-end the slave drives, by name (``common.app.build.BACKENDS``)."""

    backend: str = "simulated"
    scene: str = ""      # mujoco: the MJCF file ("" = the shipped rig, slave/scenes/rig.xml)
    mapping: str = ""    # mujoco: the TOML mapping of its parts ("" = the shipped rig's, or rig.toml's names)


@dataclass
class Scenario:
    name: str = "paper"
    description: str = ""
    duration_s: float = 120.0
    seed: int = 1
    correction: str = "full"
    dt_s: float = 0.001
    link: LinkParams = field(default_factory=LinkParams)
    arm: ArmParams = field(default_factory=lambda: ArmParams(load_N=2.0))
    servo: ServoParams = field(default_factory=ServoParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    environment: EnvironmentParams = field(default_factory=EnvironmentParams)
    apriori: AprioriParams = field(default_factory=AprioriParams)
    contact: ContactParams = field(default_factory=ContactParams)
    sals: SalsParams = field(default_factory=SalsParams)
    slave: SlaveSection = field(default_factory=SlaveSection)
    master: MasterSection = field(default_factory=MasterSection)
    hardware: HardwareSection = field(default_factory=HardwareSection)
    model_change: ModelChange = field(default_factory=ModelChange)
    camera: CameraParams = field(default_factory=CameraParams)
    operator: OperatorParams = field(default_factory=OperatorParams)
    realtime: RealtimeSection = field(default_factory=RealtimeSection)

    # ---- derived --------------------------------------------------------------
    def true_environment(self) -> tuple[Model, list[float]]:
        """The simulator's environment: base terms plus the hidden effects."""
        e = self.environment
        terms: list[str] = ["mass"]
        theta: list[float] = [e.mass_kg]
        if "hunt_crossley" in e.hidden:
            terms.append(f"hunt_crossley(n={e.hunt_crossley_n:g})")
            theta += [e.hunt_crossley_k, e.hunt_crossley_lambda]
        else:
            terms += ["damping", "stiffness"]
            theta += [e.damping_Ns_m, e.stiffness_N_m]
        extra = {"coulomb": e.coulomb_N, "cubic_stiffness": e.cubic_stiffness_k3, "quadratic_damping": e.quadratic_damping_c2}
        for h in e.hidden:
            if h in extra:
                terms.append(h)
                theta.append(extra[h])
        return Model(terms), theta

    def apriori_environment(self) -> tuple[Model, list[float]]:
        a = self.apriori
        return Model(BASE_TERMS), [a.mass_kg, a.damping_Ns_m, a.stiffness_N_m]

    def validate(self) -> "Scenario":
        def bad(key, why):
            raise ScenarioError(f"scenario {self.name!r}: {key} {why}")

        if not (self.duration_s > 0):
            bad("duration_s", f"must be > 0, got {self.duration_s}")
        if not (1e-5 <= self.dt_s <= 0.01):  # 1e-300 s passed "> 0" and asked for 1e300 periods
            bad("dt_s", f"must be in [1e-05, 0.01] s, got {self.dt_s}")
        if self.correction not in CORRECTIONS:
            bad("correction", f"must be {', '.join(CORRECTIONS[:-1])} or {CORRECTIONS[-1]}, got {self.correction!r}")
        if not (self.link.delay_s >= 0) or not math.isfinite(self.link.delay_s):
            bad("link.delay_s", f"must be >= 0, got {self.link.delay_s}")
        if not (self.link.max_round_trip_s > 0) or not math.isfinite(self.link.max_round_trip_s):
            bad("link.max_round_trip_s", f"must be > 0 s, got {self.link.max_round_trip_s}")
        for k in ("cmd_rate_hz", "state_rate_hz"):
            v = getattr(self.link, k)
            if not (0 < v <= 1.0 / self.dt_s + 1e-9):
                bad(f"link.{k}", f"must be in (0, {1.0 / self.dt_s:g}] Hz, got {v}")
        e = self.environment
        if e.mass_kg <= 0:
            bad("environment.mass_kg", f"must be > 0, got {e.mass_kg}")
        for k in ("damping_Ns_m", "stiffness_N_m", "coulomb_N", "hunt_crossley_k", "hunt_crossley_lambda",
                  "cubic_stiffness_k3", "quadratic_damping_c2"):
            if getattr(e, k) < 0:
                bad(f"environment.{k}", f"must be >= 0, got {getattr(e, k)}")
        for h in e.hidden:
            if h not in HIDDEN_EFFECTS:
                bad("environment.hidden", f"has unknown effect {h!r}; known: {', '.join(HIDDEN_EFFECTS)}")
        a = self.apriori
        if a.mass_kg <= 0:
            bad("apriori.mass_kg", f"must be > 0, got {a.mass_kg}")
        if a.damping_Ns_m < 0 or a.stiffness_N_m < 0:
            bad("apriori", "damping_Ns_m and stiffness_N_m must be >= 0")
        if self.model_change.add_effects:
            try:
                Model(list(BASE_TERMS) + list(self.model_change.add_effects))
            except ValueError as ex:
                bad("model_change.add_effects", str(ex))
            if not (0 <= self.model_change.at_s <= self.duration_s):
                bad("model_change.at_s", f"must be within the run (0..{self.duration_s:g} s), got {self.model_change.at_s}")
        if not (0 < self.camera.fps <= 120):
            bad("camera.fps", f"must be in (0, 120], got {self.camera.fps}")
        if not (1 <= self.camera.quality <= 100) or self.camera.record_every < 1:
            bad("camera", "quality must be 1..100 and record_every >= 1")
        if not all(v == 0 or 16 <= v <= 4096 for v in (self.camera.width, self.camera.height)):
            bad("camera", f"width and height must be 16..4096 px, got {self.camera.width}x{self.camera.height}")
        if self.hardware.backend == "mujoco":
            for k in ("scene", "mapping"):
                v = getattr(self.hardware, k)
                if v and not Path(v).is_file():
                    bad(f"hardware.{k}", f"is not a file: {v!r}")
        if self.slave.watchdog_s <= 0:
            bad("slave.watchdog_s", f"must be > 0, got {self.slave.watchdog_s}")
        if not self.master.max_feedback_force_N > 0:
            bad("master.max_feedback_force_N", f"must be > 0 N, got {self.master.max_feedback_force_N}")
        if not self.master.max_feedback_rate_N_s > 0:
            bad("master.max_feedback_rate_N_s", f"must be > 0 N/s, got {self.master.max_feedback_rate_N_s}")
        for sect, obj in (("arm", self.arm), ("servo", self.servo), ("sensors", self.sensors),
                          ("contact", self.contact), ("sals", self.sals), ("operator", self.operator)):
            try:
                obj.validate(sect)
            except ValueError as ex:
                raise ScenarioError(f"scenario {self.name!r}: {ex}") from None
        self._validate_hostile(bad)
        return self

    def _validate_hostile(self, bad) -> None:
        """Values each section's own check lets through and the run then trips on (issue 13, item 13)."""
        nyquist = 0.5 / self.dt_s
        if not 0 <= self.seed < 2**32 - 1:  # numpy's generators take 0..2^32-1 (the shapers use seed + 1)
            bad("seed", f"must be 0..{2**32 - 2}, got {self.seed}")
        r = self.sensors.encoder_resolution_m
        if not (r == 0 or 1e-12 <= r <= 1.0):  # 5e-324 m: x / resolution overflowed to infinity
            bad("sensors.encoder_resolution_m", f"must be 0 (none) or 1e-12..1 m, got {r}")
        for k in ("cmd_rate_hz", "state_rate_hz"):  # 5e-324 Hz passed "> 0" and divided by zero in the run
            if not getattr(self.link, k) >= MIN_RATE_HZ:
                bad(f"link.{k}", f"must be at least {MIN_RATE_HZ:g} Hz, got {getattr(self.link, k)}")
        if self.hardware.backend not in HARDWARE_BACKENDS:
            bad("hardware.backend", f"must be one of {', '.join(HARDWARE_BACKENDS)}, got {self.hardware.backend!r}")
        if self.duration_s > MAX_DURATION_S:
            bad("duration_s", f"must be at most {MAX_DURATION_S:g} s (a day: the lock-step simulator holds the whole "
                              f"run in memory), got {self.duration_s}")
        for key, v in (("servo.velocity_filter_hz", self.servo.velocity_filter_hz), ("sals.filter_hz", self.sals.filter_hz)):
            if not (0 < v < nyquist):
                bad(key, f"must be in (0, {nyquist:g}) Hz, below the Nyquist frequency of dt_s = {self.dt_s:g} s, got {v}")
        for k in ("history_s", "release_s", "settle_free_s", "confirm_s"):  # buffers of duration / dt samples
            if not getattr(self.contact, k) <= MAX_BUFFER_S:
                bad(f"contact.{k}", f"must be at most {MAX_BUFFER_S:g} s, got {getattr(self.contact, k)}")
        if not self.contact.tare_tau_s > 0:
            bad("contact.tare_tau_s", f"must be > 0 s, got {self.contact.tare_tau_s}")
        if not 1 <= self.sals.window <= MAX_SALS_WINDOW:
            bad("sals.window", f"must be 1..{MAX_SALS_WINDOW} samples (10 min at 1 kHz), got {self.sals.window}")
        if not self.sals.cond_limit >= 1:
            bad("sals.cond_limit", f"must be >= 1, got {self.sals.cond_limit}")
        # the arm's physics (common/physics.py, semi-implicit Euler; 0.5 ms sub-steps in the master's virtual arm)
        # integrates a damping stably for b·h/M < 2; this asks b·h/M <= 1. 1e12 N·s/m made the run NaN mid-way
        for key, b in (("arm.damping_Ns_m", self.arm.damping_Ns_m), ("arm.brake_Ns_m", self.arm.brake_Ns_m)):
            if not b <= self.arm.mass_kg / _PHYSICS_SUBSTEP_S:
                bad(key, f"must be at most {self.arm.mass_kg / _PHYSICS_SUBSTEP_S:g} N·s/m (arm.mass_kg / 0.5 ms: what "
                         f"the simulated arm integrates stably), got {b}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# ---------------------------------------------------------------------------
# loading


def available() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("common.app.scenarios").iterdir() if p.name.endswith(".toml"))


def _read_toml(name_or_path: str) -> tuple[dict, str]:
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        text, label = p.read_text(), str(p)
    else:
        res = resources.files("common.app.scenarios") / f"{name_or_path}.toml"
        if not res.is_file():
            raise ScenarioError(f"no scenario {name_or_path!r}: not a file, and not one of {', '.join(available())}")
        text, label = res.read_text(), name_or_path
    try:
        return tomllib.loads(text), label
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(f"scenario {label}: not valid TOML: {e}") from None


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def _resolve(name_or_path: str, depth: int = 0) -> dict:
    if depth > 8:
        raise ScenarioError(f"scenario {name_or_path}: 'extends' chain too deep")
    data, _ = _read_toml(name_or_path)
    parent = data.pop("extends", None)
    if parent is not None:
        if not isinstance(parent, str):
            raise ScenarioError(f"scenario {name_or_path}: extends must be a scenario name")
        data = _merge(_resolve(parent, depth + 1), data)
    return data


def _build(cls, data: dict, where: str):
    if not isinstance(data, dict):
        raise ScenarioError(f"{where} must be a table")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    default = cls()
    for k, v in data.items():
        key = f"{where}.{k}" if where else k
        if k not in fields:
            raise ScenarioError(f"unknown scenario key {key!r}; expected one of {', '.join(fields)}")
        cur = getattr(default, k)
        if dataclasses.is_dataclass(cur):
            kwargs[k] = _build(type(cur), v, key)
            continue
        kwargs[k] = _coerce(cur, v, key)
    return cls(**kwargs)


def _coerce(cur, v, key):
    if isinstance(cur, bool):
        if not isinstance(v, bool):
            raise ScenarioError(f"scenario key {key!r} must be true or false, got {v!r}")
        return v
    if isinstance(cur, float):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ScenarioError(f"scenario key {key!r} must be a number, got {v!r}")
        if not math.isfinite(v):
            raise ScenarioError(f"scenario key {key!r} must be finite, got {v!r}")
        return float(v)
    if isinstance(cur, int):
        if isinstance(v, bool) or not isinstance(v, int):
            raise ScenarioError(f"scenario key {key!r} must be an integer, got {v!r}")
        return v
    if isinstance(cur, str):
        if not isinstance(v, str):
            raise ScenarioError(f"scenario key {key!r} must be a string, got {v!r}")
        return v
    if isinstance(cur, (tuple, list)):
        if not isinstance(v, list):
            raise ScenarioError(f"scenario key {key!r} must be a list, got {v!r}")
        if cur and isinstance(cur[0], (int, float)) and not isinstance(cur[0], bool):
            if any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
                raise ScenarioError(f"scenario key {key!r} must be a list of numbers, got {v!r}")
            v = [float(x) for x in v]
        return type(cur)(v)
    return v


def load(name_or_path: str = "paper", overrides: dict | None = None) -> Scenario:
    """Load a shipped scenario by name or a TOML file by path, then apply overrides.

    ``overrides`` uses dotted keys: ``{"link.delay_s": 5.0, "environment.hidden": ["coulomb"]}``.
    """
    data = _resolve(name_or_path)
    for dotted, value in (overrides or {}).items():
        d = data
        parts = dotted.split(".")
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = value
    data.setdefault("name", Path(name_or_path).stem)
    sc = _build(Scenario, data, "")
    return sc.validate()


def load_for_node(node: str, robot: str, name_or_path: str, overrides: dict | None = None):
    """A node's robot id and scenario, or ``None`` after one line ``teleop NODE: error: ...`` on stderr."""
    import sys

    from common import wire

    try:
        return wire.check_robot_id(robot), load(name_or_path, overrides)
    except (ValueError, ScenarioError) as e:
        print(f"teleop {node}: error: {e}", file=sys.stderr)
        return None
