"""The master's 1 kHz series: its columns and one row, for the node and the lock-step loop alike."""

from __future__ import annotations

import math

MASTER_COLUMNS = ("t", "x_m", "xd_m", "x_v", "f_v", "f_reflected", "v_contact", "cmd_seq", "target_N", "geo_offset_m",
                  "env_rest_m", "k_v")


def row(t_s: float, x_m: float, xd_m: float, f_reflected_N: float, master, target_N: float) -> tuple:
    """The values of :data:`MASTER_COLUMNS` at ``t_s`` (``master`` a ``MasterController`` after its step)."""
    vm = master.vm
    return (t_s, x_m, xd_m, vm.x_v, vm.virtual_force_N, f_reflected_N, 1.0 if vm.in_contact else 0.0,
            float(master.seq), target_N, vm.geo.offset_m, vm.env_rest_m, stiffness_of(vm))


def stiffness_of(vm) -> float:
    """The virtual environment's stiffness (N/m), NaN when its model has no stiffness term."""
    try:
        return vm.env_theta[vm.env_model.param_names.index("stiffness")]
    except ValueError:
        return math.nan
