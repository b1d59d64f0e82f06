"""Bounds on data files read by ``teleop diagnose`` (issue 13, item 12).

A hostile file must end with the one-line refusal (exit 2), never a traceback
or a NaN model, and reading it must cost bounded memory. :func:`prescan_text`
walks the file once in 1 MiB chunks before any parser sees it: NUL bytes
(binary junk), bytes that are not UTF-8 (anywhere, not only on line 1) and
lines longer than :data:`MAX_LINE_BYTES` (a 2 GB line cost 12.6 GB before a
traceback; a field over the csv module's 128 KiB limit raised) are refused
naming the line. :func:`check_ranges` refuses values no measurement of this
arm gives (a time of 1e300 s, a position of 1e200 m), which pass the
finiteness check and then overflow in the derivatives into a NaN model.

Plain code: no clock; ``ValueError`` with one line on a bad file.
"""

from __future__ import annotations

import codecs

import numpy as np

#: the longest line accepted: a row of the simulator's slave.csv is ~200 bytes; 64 KiB leaves room for any
#: number of ignored columns while keeping one line's cost small
MAX_LINE_BYTES = 64 * 1024
_CHUNK = 1 << 20

#: the largest magnitude accepted per column (units of the column): a time within 30 years, a position within
#: 1 km, a force within 1 MN, velocities and accelerations far beyond any arm; beyond them squares and
#: differences overflow float64 in the fits
MAX_ABS = {"t": 1e9, "x": 1e3, "f": 1e6, "xd": 1e4, "xdd": 1e7}
#: the smallest time step accepted between rows, s (a 1 GHz sampler): below it the derivatives overflow
MIN_DT_S = 1e-9


def prescan_text(path, max_line_bytes: int = MAX_LINE_BYTES) -> None:
    """ValueError naming the first line that is binary, not UTF-8, or longer than ``max_line_bytes``."""
    dec = codecs.getincrementaldecoder("utf-8")()
    line = 1
    cur = 0  # bytes of the current line so far
    with open(path, "rb") as fh:
        while True:
            chunk = fh.read(_CHUNK)
            if not chunk:
                break
            if b"\0" in chunk:
                k = line + chunk[:chunk.index(b"\0")].count(b"\n")
                raise ValueError(f"line {k}: binary data (a NUL byte); expected a text (CSV) file")
            try:
                dec.decode(chunk)
            except UnicodeDecodeError as e:
                k = line + chunk[:max(0, e.start)].count(b"\n")
                raise ValueError(f"line {k}: not UTF-8 text (byte 0x{chunk[e.start]:02x})") from None
            parts = chunk.split(b"\n")
            lens = [cur + len(parts[0])] + [len(p) for p in parts[1:]]
            for i, n in enumerate(lens[:-1] if len(parts) > 1 else lens):
                if n > max_line_bytes:
                    raise ValueError(f"line {line + i}: longer than {max_line_bytes} bytes")
            cur = lens[-1] if len(parts) > 1 else lens[0]
            if cur > max_line_bytes:
                raise ValueError(f"line {line + len(parts) - 1}: longer than {max_line_bytes} bytes")
            line += len(parts) - 1
        try:
            dec.decode(b"", final=True)
        except UnicodeDecodeError:
            raise ValueError(f"line {line}: not UTF-8 text (the file ends inside a character)") from None


def check_ranges(data: dict) -> None:
    """ValueError naming the first row whose value is beyond :data:`MAX_ABS`, or whose time step is below
    :data:`MIN_DT_S`. Rows are numbered as in the file's data (1 = the first row after the header)."""
    for c, lim in MAX_ABS.items():
        v = data.get(c)
        if v is None or len(v) == 0:
            continue
        bad = np.flatnonzero(~(np.abs(v) <= lim))
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"row {i + 1}, column '{c}': {float(v[i])!r} is beyond ±{lim:g}, no measurement of this arm")
    t = data.get("t")
    if t is not None and len(t) > 1:
        d = np.diff(t)
        small = np.flatnonzero(~(d >= MIN_DT_S))
        if small.size:
            i = int(small[0]) + 1
            raise ValueError(f"row {i + 1}, column 't': {float(d[i - 1])!r} s after the previous row, less than "
                             f"{MIN_DT_S:g} s")
