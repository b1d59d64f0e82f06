"""A memory effect as a user term: force relaxation (a Maxwell element), for `teleop diagnose --effects-file`.

A viscoelastic object pressed and held pushes back less and less: a spring k_r
in series with a damper (time constant τ) in parallel with the object's own
spring. Its force is k_r·z with the Maxwell element's stretch

    z(t) = Σ e^{−(t − s)/τ} Δx(s)   over the samples s of the current contact,

which needs the history of the contact, not only (x, ẋ, ẍ). A term with
``context=True`` gets a fourth argument, the contact context
(:class:`common.diagnosis.records.ContactContext`): per sample the time ``t``,
the contact's index ``episode``, its start ``t_on``, the time since it started
``t_in`` and its contact position ``x_c``. The samples come in time order (all
contact samples, or an evenly decimated subset of them), so the recursion below
is exact at the samples it is given. Usage::

    teleop diagnose data.csv --effects-file docs/examples/relaxation.py
    teleop diagnose data.csv --effects-file docs/examples/relaxation.py --add "relaxation(tau=0.4)"

τ is fixed per spec (default 0.5 s); try a few, or register several. A context
term runs in the offline diagnosis only: the slave's 1 kHz model has no history.
"""

import math

import numpy as np

from common.terms import Term, register


def maxwell_stretch(x, ctx, tau: float) -> np.ndarray:
    """z: the Maxwell element's stretch, restarted at every contact (first sample: z = x)."""
    x = np.asarray(x, dtype=float)
    z = np.empty_like(x)
    t, ep = ctx.t, ctx.episode
    acc = 0.0
    for i in range(len(x)):
        if i == 0 or ep[i] != ep[i - 1]:
            acc = x[i]
        else:
            acc = acc * math.exp(-(t[i] - t[i - 1]) / tau) + (x[i] - x[i - 1])
        z[i] = acc
    return z


@register("relaxation")
def relaxation(tau: float = 0.5) -> Term:
    """Force relaxation k_r·z(τ): decays with time constant τ while the position stands still."""
    if not tau > 0:
        raise ValueError("relaxation: tau must be > 0")
    return Term(
        name="relaxation", params=("k_r",), units=("N/m",), symbols=(f"z_τ={tau:g}s",),
        meaning="viscoelastic relaxation: the force falls during a hold with time constant τ (a Maxwell element)",
        regressor=lambda x, xd, xdd, ctx: maxwell_stretch(x, ctx, tau),
        scalar=lambda x, xd, xdd: (float("nan"),),   # needs the history: offline only
        bounds=((0.0, math.inf),), spec=f"relaxation(tau={tau:g})" if tau != 0.5 else "relaxation",
        args={"tau": tau}, context=True,
    )
