"""Export an MCAP recording (a file, a run directory, or its recording/) to CSV.

``teleop export RUN --csv`` writes one CSV per recorded key (camera frames
excepted) into ``RUN/csv/`` (or ``--out DIR``): ``<node>__<key>.csv`` with a
``t`` column (the recording node's clock, s) and the message's numeric fields
flattened (``common.shell.recording.export_csv``); they load with
``numpy.genfromtxt(path, delimiter=",", names=True)`` or ``pandas.read_csv``.
``--info`` prints what each recording holds instead. ``--series`` also writes
the node's 1 kHz series as ``<node>_log.csv``: from ``<node>_log.npz``, or,
for a node that was killed before it could write it, from the whole chunks of
its spill folder ``<node>_log.spill/`` (``common.shell.series.read_spill``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def add_arguments(p) -> None:
    p.add_argument("run", metavar="RUN", help="an .mcap file, a directory of them, or a run directory (teleop demo "
                   "--out, whose recordings are in RUN/recording/)")
    p.add_argument("--csv", action="store_true", help="write CSV files (the default action)")
    p.add_argument("--out", metavar="DIR", help="where to write the CSV files (default RUN/csv, or next to the file)")
    p.add_argument("--info", action="store_true", help="print a summary of each recording (topics, counts, times)")
    p.add_argument("--series", action="store_true",
                   help="also the 1 kHz series of each node (<node>_log.npz, or the spill folder a killed node left) "
                        "as <node>_log.csv")


def _series(where: Path, out: Path) -> list[Path]:
    """<node>_log.csv from each <node>_log.npz in ``where``, or from <node>_log.spill/ where there is no npz."""
    import numpy as np

    from common.shell.series import read_spill

    written = []
    found = {p.stem: p for p in sorted(where.glob("*_log.npz"))}
    for d in sorted(where.glob("*_log.spill")):
        if d.is_dir() and d.stem not in found:
            found[d.stem] = d
    for stem, p in sorted(found.items()):
        if p.is_dir():
            cols = read_spill(p)
        else:
            with np.load(p) as z:
                n = z["t"].shape if "t" in z.files else None
                cols = {k: z[k] for k in z.files if n is not None and z[k].shape == n and z[k].dtype.kind == "f"}
        if not cols or "t" not in cols:
            continue
        out.mkdir(parents=True, exist_ok=True)
        dst = out / f"{stem}.csv"
        names = list(cols)
        np.savetxt(dst, np.column_stack([cols[k] for k in names]), delimiter=",", header=",".join(names),
                   comments="", fmt="%.10g")
        written.append(dst)
    return written


def _sources(run: Path) -> tuple[Path, list[Path]]:
    if run.is_file():
        return run, [run]
    if run.is_dir():
        files = sorted(run.glob("*.mcap"))
        if not files and (run / "recording").is_dir():
            run = run / "recording"
            files = sorted(run.glob("*.mcap"))
        return run, files
    return run, []


def run(args) -> int:
    from common.shell.recording import export_csv, recording_info

    src = Path(args.run)
    where, files = _sources(src)
    if not files and not (args.series and src.is_dir() and (list(src.glob("*_log.npz")) or
                                                             list(src.glob("*_log.spill")))):
        print(f"teleop export: error: no .mcap recording at {src}", file=sys.stderr)
        return 2
    if args.info:
        for f in files:
            info = recording_info(f)
            print(json.dumps({"file": str(f), **info}, default=str))
        if not args.csv:
            return 0
    if args.out:
        out = Path(args.out)
    elif src.is_file():
        out = src.parent / "csv"
    else:
        out = (where.parent if where.name == "recording" else where) / "csv"
    written = []
    for f in files:
        try:
            written += export_csv(f, out)
        except ValueError as e:
            print(f"teleop export: error: {f}: {e}", file=sys.stderr)
            return 2
    if args.series:
        written += _series(where if where.is_dir() else where.parent, out)
    for p in written:
        print(p)
    print(f"teleop export: {len(written)} CSV file(s) in {out}", file=sys.stderr)
    return 0
