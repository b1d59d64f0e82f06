#!/usr/bin/env python3
"""The offline Debian base of the image: mmdebstrap against debootstrap, alternated in one run (issue 15).

    .venv/bin/python bench/bench_image_base.py [--rounds 2]     # root, a running dockerd, both tools installed

Each round makes ``teleop-bench-base:<tool>`` with each tool (the order swapped every round), as
docker/build_image.py makes ``teleop-vpm-base:bookworm`` on a fresh machine (the rootfs from the mirror apt uses,
``docker import``, the python3 check), and removes it again. Prints each time and size, then the medians and
their ratio, as one JSON line at the end.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _build_image():
    spec = importlib.util.spec_from_file_location("build_image", ROOT / "docker" / "build_image.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rounds", type=int, default=2)
    args = p.parse_args(argv)
    bi = _build_image()
    tools = ["mmdebstrap", "debootstrap"]
    missing = [t for t in tools if bi.shutil.which(t) is None]
    why = "no Docker engine answers (start dockerd)" if not bi.docker_ok() else \
        "needs root" if os.geteuid() != 0 else f"not installed: {', '.join(missing)}" if missing else None
    if why:  # `make bench` runs every bench: one line, not a failure
        print(f"bench_image_base: skipped: {why}")
        return 0
    times: dict[str, list[float]] = {t: [] for t in tools}
    sizes: dict[str, int] = {}
    for r in range(args.rounds):
        for tool in (tools if r % 2 == 0 else tools[::-1]):
            name = f"teleop-bench-base:{tool}"
            subprocess.run(["docker", "rmi", "-f", name], capture_output=True)
            t0 = time.monotonic()
            bi.build_offline_base(name, tool=tool)
            dt = time.monotonic() - t0
            size = int(subprocess.run(["docker", "image", "inspect", "--format", "{{.Size}}", name],
                                      capture_output=True, text=True).stdout.strip() or 0)
            subprocess.run(["docker", "rmi", "-f", name], capture_output=True)
            times[tool].append(dt)
            sizes[tool] = size
            print(f"round {r + 1} {tool}: {dt:.1f} s, {size / 1e6:.0f} MB", flush=True)
    med = {t: statistics.median(v) for t, v in times.items()}
    print(json.dumps({"median_s": {t: round(v, 1) for t, v in med.items()},
                      "runs_s": {t: [round(x, 1) for x in v] for t, v in times.items()},
                      "size_MB": {t: round(v / 1e6) for t, v in sizes.items()},
                      "debootstrap_over_mmdebstrap": round(med["debootstrap"] / med["mmdebstrap"], 2)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
