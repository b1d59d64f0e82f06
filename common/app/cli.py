"""The `teleop` command: one entry point, one subcommand per job.

    teleop sim        lock-step simulation of master, link and slave (deterministic)
    teleop diagnose   compare a model with measurements, find the missing effect
    teleop slave      the slave node over Zenoh          (see `teleop slave --help`)
    teleop master     the master node over Zenoh
    teleop netem      the link emulator between two Zenoh networks
    teleop demo       slave + netem + master on loopback, with a report
    teleop export     MCAP recording -> CSV
    teleop certs      test CA, certificates and mTLS + access-control Zenoh configs

Errors in what the user gave (a scenario key, a flag value, a CSV cell) end
with one line naming it and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

# One BLAS thread unless the user says otherwise (set before numpy is first imported). The project's linear
# algebra is tall and narrow (n×q with q ≲ 20: the diagnosis's Gram sums, the nodes' small models), memory-bound,
# where OpenBLAS's threads only spin: on the 2-core machine they made `teleop diagnose` of a 10 min record cost
# 4.4 CPU s instead of 1.7 s (docs/performance.md, issue 12), the same numbers either way.
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

# subcommand -> "module" exposing add_arguments(parser) and run(args) -> int, or "module:NAME" exposing
# NAME_arguments(parser) and NAME_run(args) -> int
SUBCOMMANDS = {
    "sim": ("common.app.sim_cmd", "run the paper's system in lock-step virtual time and write a report"),
    "diagnose": ("common.app.diagnose_cmd", "compare the model with measurements; rank the missing physical effects"),
    "slave": ("common.app.node_cmds:slave", "run the slave node (HAL, servo, SALS) over Zenoh"),
    "master": ("common.app.node_cmds:master", "run the master node (operator, virtual model, corrections) over Zenoh"),
    "netem": ("common.app.node_cmds:netem",
              "forward between a master-side and a slave-side Zenoh network with delay shaping"),
    "demo": ("common.app.demo", "start slave, netem and master on loopback and write a report"),
    "export": ("common.app.export_cmd", "export an MCAP recording to CSV"),
    "certs": ("common.app.certs_cmd", "make a test CA, certificates and mTLS/access-control Zenoh configs"),
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teleop", description="Force-reflecting teleoperation over long time delays "
                                "with an on-line corrected virtual predictive model.")
    sub = p.add_subparsers(dest="command", metavar="COMMAND")
    for name, (target, help_) in SUBCOMMANDS.items():
        mod, _, fn = target.partition(":")
        try:
            m = importlib.import_module(mod)
        except ModuleNotFoundError as e:
            if e.name and e.name.startswith(mod.split(".")[0]) and e.name == mod:
                continue  # subcommand not shipped in this build
            raise
        add, run = ((getattr(m, f"{fn}_arguments"), getattr(m, f"{fn}_run")) if fn else (m.add_arguments, m.run))
        doc = help_ if fn else (m.__doc__ or help_).strip().splitlines()[0]
        sp = sub.add_parser(name, help=help_, description=doc)
        add(sp)
        sp.set_defaults(_run=run)
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except KeyboardInterrupt:
        print("teleop: interrupted", file=sys.stderr)
        return 130
    except UserError as e:
        print(f"teleop {args.command}: error: {e}", file=sys.stderr)
        return 2


class UserError(Exception):
    """Bad input from the user: reported as one line, exit status 2."""


def out_dir(path: str | None, default_name: str) -> Path:
    d = Path(path) if path else Path("runs") / default_name
    d.mkdir(parents=True, exist_ok=True)
    return d


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
