"""teleop diagnose DATA: where the environment model fails and which physical effect is missing.

DATA is a CSV with a header row: ``t`` (s), ``x`` (m, tool position along the
contact axis, increasing into the environment), ``f`` (N, contact force,
positive when pushing), optionally ``xd`` (m/s) and ``xdd`` (m/s²); other
columns are ignored (the simulator's ``slave.csv`` works as it is). An MCAP
recording (``.mcap``) is read through ``common.shell.recording``: topic
``teleop/<robot>/state``, fields ``x_s`` and ``f_s``.

Examples::

    teleop diagnose runs/paper/slave.csv
    teleop diagnose slave.csv --add coulomb --add cubic_stiffness
    teleop diagnose slave.csv --model mass,hunt_crossley(n=1.5) --json
    teleop diagnose data.csv --effects-file docs/examples/my_effect.py

Bad data (rows out of order, a missing or non-numeric cell, a missing
column) is refused with one line naming the row and the column; exit status 2.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
import time
from pathlib import Path

import numpy as np

from common import data_limits, diagnosis as D, terms as T
from common.shell import effects

try:  # the teleop CLI's error type (one line, exit status 2)
    from common.app.cli import UserError
except Exception:  # pragma: no cover - standalone use
    class UserError(Exception):
        pass

__all__ = ["add_arguments", "run", "main", "read_csv", "read_data", "result_json"]

REQUIRED = ("t", "x", "f")
OPTIONAL = ("xd", "xdd")
PROGRESS_ROWS = 100_000


# ---------------------------------------------------------------------------
# arguments


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", metavar="DATA", help="CSV (t, x, f[, xd, xdd]) or MCAP recording")
    p.add_argument("--model", metavar="TERMS", default=",".join(T.BASE_TERMS),
                   help="comma-separated term specs to start from (default: mass,damping,stiffness); "
                        "e.g. 'mass,hunt_crossley(n=1.5)'")
    p.add_argument("--add", metavar="EFFECT", action="append", default=[],
                   help="refit with this effect added and show the error before and after, per phase "
                        "(repeatable, applied in order); hunt_crossley fits n unless given, force_delay fits d, "
                        "contact_position fits one rest position for all contacts")
    p.add_argument("--effects-file", metavar="FILE", action="append", default=[], help=effects.HELP)
    p.add_argument("--library", metavar="NAMES", default=None,
                   help="comma-separated candidate effects to try (default: every registered term, force_delay "
                        "and contact_position)")
    p.add_argument("--contact-position", metavar="M", type=float, default=None,
                   help="contact position in m (default: found per contact episode from the force step)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="directory for the HTML report and plots (default: DATA_diagnosis next to the data)")
    p.add_argument("--no-report", action="store_true", help="skip the HTML page and plots")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout (instead of text)")
    p.add_argument("--folds", type=int, default=5, help="contiguous cross-validation folds (default 5)")
    p.add_argument("--robot", default=None, help="robot name in an MCAP recording (default: the first found)")
    p.add_argument("--quiet", action="store_true", help="no progress on stderr")


# ---------------------------------------------------------------------------
# reading data


def _sniff_delimiter(header: str) -> str:
    for d in (",", ";", "\t"):
        if d in header:
            return d
    return ","


def _where(path, row: int, col: str) -> str:
    return f"{path}: row {row} (line {row + 1}), column '{col}'"


def _check_cell(path, row: int, col: str, text: str) -> float:
    s = text.strip()
    if s == "" or s.lower() in ("nan", "na", "n/a", "null", "none", "-"):
        raise UserError(f"{_where(path, row, col)}: missing value" + (f" ({s!r})" if s else ""))
    try:
        v = float(s)
    except ValueError:
        raise UserError(f"{_where(path, row, col)}: {s!r} is not a number") from None
    if not math.isfinite(v):
        raise UserError(f"{_where(path, row, col)}: {s!r} is not a finite number")
    return v


def _header(path):
    with open(path, "r", encoding="utf-8-sig", newline="") as fh:
        first = fh.readline()
    if not first.strip():
        raise UserError(f"{path}: line 1 (header): empty; expected a header with columns t, x, f")
    delim = _sniff_delimiter(first)
    names = [c.strip().strip('"').strip() for c in next(csv.reader([first], delimiter=delim))]
    lower = [c.lower() for c in names]
    idx = {}
    for c in REQUIRED + OPTIONAL:
        if c in lower:
            idx[c] = lower.index(c)
    for c in REQUIRED:
        if c not in idx:
            raise UserError(f"{path}: row 0 (line 1, header), column '{c}': missing; the header has "
                            f"{', '.join(repr(n) for n in names) or 'no columns'} (need t, x, f)")
    return delim, names, idx


def _slow_scan(path, delim, idx):
    """Row-by-row parse that names the first bad cell; returns the columns when all is well."""
    cols = {c: [] for c in idx}
    order = sorted(idx, key=idx.get)
    need = max(idx.values()) + 1
    prev_t = None
    row = 0
    with open(path, "r", encoding="utf-8-sig", newline="") as fh:
        rd = csv.reader(fh, delimiter=delim)
        next(rd, None)
        for fields in rd:
            row += 1
            if not fields or all(not f.strip() for f in fields):
                raise UserError(f"{_where(path, row, 't')}: missing value (empty row)")
            if len(fields) < need:
                missing = [c for c in order if idx[c] >= len(fields)][0]
                raise UserError(f"{_where(path, row, missing)}: missing value (the row has {len(fields)} "
                                f"fields, the header {need} or more)")
            for c in order:
                v = _check_cell(path, row, c, fields[idx[c]])
                if c == "t":
                    if prev_t is not None and not v > prev_t:
                        what = "repeats" if v == prev_t else "is before"
                        raise UserError(f"{_where(path, row, 't')}: time {fields[idx[c]].strip()} s {what} the "
                                        f"previous row's {prev_t:g} s (rows out of order)")
                    prev_t = v
                cols[c].append(v)
    if row == 0:
        raise UserError(f"{path}: row 1 (line 2), column 't': no data rows after the header")
    return {c: np.asarray(v, dtype=float) for c, v in cols.items()}


def read_csv(path) -> dict:
    """Columns t, x, f (and xd, xdd if present) as float arrays; UserError (one line) on bad data."""
    path = str(path)
    try:  # binary junk, bad UTF-8 on any line, a line past the limit: refused before a parser holds it
        data_limits.prescan_text(path)
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except (ValueError, OSError) as e:
        raise UserError(f"{path}: {e}") from None
    try:
        delim, names, idx = _header(path)
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except UnicodeDecodeError:
        raise UserError(f"{path}: line 1: not a text (UTF-8) file") from None
    order = sorted(idx, key=idx.get)
    try:  # fast path: numpy's C parser; any trouble -> the slow scan names the cell
        arr = np.loadtxt(path, delimiter=delim, skiprows=1, usecols=[idx[c] for c in order], comments=None,
                         ndmin=2, dtype=float, encoding="utf-8-sig")
        if arr.shape[0] == 0 or not np.all(np.isfinite(arr)):
            raise ValueError("non-finite")
        data = {c: arr[:, k].copy() for k, c in enumerate(order)}
        if not np.all(np.diff(data["t"]) > 0):
            raise ValueError("order")
        return data
    except UserError:
        raise
    except Exception:
        return _slow_scan(path, delim, idx)


def _field(msg, name):
    if isinstance(msg, dict):
        return msg.get(name)
    return getattr(msg, name, None)


def read_mcap(path, robot: str | None = None) -> dict:
    try:
        from common.shell.recording import read_recording
    except ImportError:
        raise UserError(f"{path}: reading MCAP recordings needs common/shell/recording.py (read_recording)") from None
    pat = re.compile(r"^teleop/([^/]+)/state$")
    rows: dict[str, list] = {}
    for rec in read_recording(path):
        m = pat.match(rec.topic)
        if not m:
            continue
        name = m.group(1)
        if robot is not None and name != robot:
            continue
        x = _field(rec.msg, "x_s")
        x = _field(rec.msg, "x_s_m") if x is None else x
        f = _field(rec.msg, "f_s")
        f = _field(rec.msg, "f_s_N") if f is None else f
        if x is None or f is None:
            continue
        rows.setdefault(name, []).append((float(rec.t_s), float(x), float(f)))
    if not rows:
        want = f"teleop/{robot}/state" if robot else "teleop/<robot>/state"
        raise UserError(f"{path}: no {want} messages with fields x_s and f_s")
    name = sorted(rows)[0]
    a = np.asarray(rows[name], dtype=float)
    a = a[np.argsort(a[:, 0], kind="stable")]
    keep = np.concatenate([[True], np.diff(a[:, 0]) > 0])
    a = a[keep]
    if not np.all(np.isfinite(a)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(a), axis=1))[0])
        raise UserError(f"{path}: message {bad + 1} on teleop/{name}/state: non-finite x_s or f_s")
    return {"t": a[:, 0], "x": a[:, 1], "f": a[:, 2], "_robot": name}


def read_data(path, robot: str | None = None) -> dict:
    if str(path).lower().endswith(".mcap"):
        data = read_mcap(path, robot)
    else:
        data = read_csv(path)
    try:  # finite is not enough: 1e300 overflows in the derivatives into a NaN model (issue 13, item 12)
        data_limits.check_ranges(data)
    except ValueError as e:
        raise UserError(f"{path}: {e}") from None
    return data


# ---------------------------------------------------------------------------
# result as JSON and text: common.diagnosis.summary (re-exported here for callers)

from common.diagnosis.summary import format_text, result_json  # noqa: E402


# ---------------------------------------------------------------------------
# run


def _progress_printer(enabled: bool):
    t0 = time.perf_counter()

    def prog(stage, frac=None):
        if enabled:
            print(f"teleop diagnose: {time.perf_counter() - t0:6.2f} s  {stage}", file=sys.stderr, flush=True)

    return prog


def load_effects_files(files) -> None:
    try:
        effects.load_effects_files(files)
    except effects.EffectsFileError as e:
        raise UserError(str(e)) from None


def _check_specs(specs, what):
    for s in specs:
        if D.parse_delay(s) is not None or (what == "--add" and s.strip() == "contact_position"):
            continue
        try:
            T.parse_spec(s)
        except ValueError as e:
            msg = str(e)
            if what == "--add" and "known:" in msg:
                msg += ", " + ", ".join(D.special_effects())
            raise UserError(f"{what}: {msg}") from None


def run(args) -> int:
    t_start = time.perf_counter()
    timings = {}
    load_effects_files(args.effects_file)
    model = D.split_specs(args.model)
    _check_specs(model, "--model")
    _check_specs(args.add, "--add")
    library = None
    if args.library:
        library = D.split_specs(args.library)
        known = set(D.default_library())
        for n in library:
            if n not in known:
                raise UserError(f"--library: unknown effect {n!r}; known: {', '.join(sorted(known))}")
    if args.folds < 2:
        raise UserError("--folds: need at least 2")
    cp = args.contact_position
    if cp is not None and not (math.isfinite(cp) and abs(cp) <= data_limits.MAX_ABS["x"]):
        raise UserError(f"--contact-position: {cp!r} must be a finite position within ±{data_limits.MAX_ABS['x']:g} m")
    t0 = time.perf_counter()
    data = read_data(args.data, args.robot)
    timings["read_s"] = time.perf_counter() - t0
    n = len(data["t"])
    prog = _progress_printer(not args.quiet and n >= PROGRESS_ROWS)
    prog(f"read {n} rows in {timings['read_s']:.2f} s")
    t0 = time.perf_counter()
    try:
        prep = D.prepare(data["t"], data["x"], data["f"], data.get("xd"), data.get("xdd"),
                         contact_position_m=args.contact_position)
    except ValueError as e:
        raise UserError(f"{args.data}: {e}") from None
    if "_robot" in data:
        prep.notes.append(f"MCAP: teleop/{data['_robot']}/state")
    timings["prepare_s"] = time.perf_counter() - t0
    prog(f"derivatives, {len(prep.episodes)} contact episodes, phases")
    if len(prep.contact_idx) < 20:
        raise UserError(f"{args.data}: no contact found: the force never rises clearly above the noise floor "
                        f"({prep.noise_floor_N:.3g} N) with x beyond the contact position")
    t0 = time.perf_counter()
    try:
        dg = D.diagnose(prep, model=model, library=library, add=args.add, folds=args.folds, progress=prog)
    except ValueError as e:
        raise UserError(str(e).splitlines()[0]) from None
    timings["diagnose_s"] = time.perf_counter() - t0
    report_path = None
    if not args.no_report:
        t0 = time.perf_counter()
        out = Path(args.out) if args.out else _default_out(args.data)
        from common.diagnosis import report_html as diagnose_report
        prog("writing the report")
        report_path = str(diagnose_report.write_report(dg, out, str(args.data)))
        timings["report_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_start
    if args.json:
        print(json.dumps(result_json(dg, args.data, report_path, timings), indent=1, ensure_ascii=False))
    else:
        print(format_text(dg, args.data, report_path))
    prog(f"done in {timings['total_s']:.2f} s")
    return 0


def _default_out(data) -> Path:
    p = Path(data)
    return p.with_name(p.stem + "_diagnosis")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="teleop diagnose", description=__doc__.strip().splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(run(args) or 0)
    except UserError as e:
        print(f"teleop diagnose: error: {e}", file=sys.stderr)
        return 2
    except (ArithmeticError, MemoryError, csv.Error, UnicodeDecodeError) as e:  # a file beyond what the checks know
        print(f"teleop diagnose: error: {args.data}: {type(e).__name__}: {str(e).splitlines()[0][:200] if str(e) else ''}",
              file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
