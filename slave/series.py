"""The slave's 1 kHz series: its columns and one row, for the node and the lock-step loop alike.

``x_true``/``f_true`` are a simulated back-end's truth (NaN on real hardware); the node's recording adds the
watchdog state (:data:`WATCHDOG_CODE`).
"""

from __future__ import annotations

import math

SLAVE_COLUMNS = ("t", "x", "f", "motor_N", "x_ref", "in_contact", "contact_position_m", "cmd_seq", "cmd_age_s",
                 "x_true", "f_true")
SLAVE_LOG_COLUMNS = SLAVE_COLUMNS + ("watchdog",)
WATCHDOG_CODE = {"idle": 0.0, "ok": 1.0, "hold": 2.0}


def row(t_s: float, slave, position_m: float, motor_N: float, x_true_m: float = math.nan,
        f_true_N: float = math.nan) -> tuple:
    """The values of :data:`SLAVE_COLUMNS` at ``t_s`` (``slave`` a ``SlaveController`` after its step)."""
    c = slave.contact
    cp = c.contact_position_m
    return (t_s, position_m, slave.f, motor_N, slave.servo.x_ref, 1.0 if c.in_contact else 0.0,
            math.nan if cp is None else cp, float(slave.applied_seq),
            0.0 if slave.applied_t is None else max(0.0, t_s - slave.applied_t), x_true_m, f_true_N)
