"""The master's 1 kHz series: its columns and one row, for the node and the lock-step loop alike."""

from __future__ import annotations

import math

#: ``f_reflected``: the method's force (the virtual model's, or the measured one in ``direct``), what the metrics
#: compare with the measured force; ``f_device``: after the haptic safety layer (master/haptic_limit.py), what the
#: operator's hand felt
MASTER_COLUMNS = ("t", "x_m", "xd_m", "x_v", "f_v", "f_reflected", "v_contact", "cmd_seq", "target_N", "geo_offset_m",
                  "env_rest_m", "k_v", "f_device")


def row(t_s: float, x_m: float, xd_m: float, f_device_N: float, master, target_N: float) -> tuple:
    """The values of :data:`MASTER_COLUMNS` at ``t_s`` (``master`` a ``MasterController`` after its step;
    ``f_device_N`` what its step returned)."""
    vm = master.vm
    return (t_s, x_m, xd_m, vm.x_v, vm.virtual_force_N, master.reflected_N, 1.0 if vm.in_contact else 0.0,
            float(master.seq), target_N, vm.geo.offset_m, vm.env_rest_m, stiffness_of(vm), f_device_N)


def stiffness_of(vm) -> float:
    """The virtual environment's stiffness (N/m), NaN when its model has no stiffness term."""
    try:
        return vm.env_theta[vm.env_model.param_names.index("stiffness")]
    except ValueError:
        return math.nan
