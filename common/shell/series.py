"""Columns of float64 a node logs every period, with memory bounded for runs of hours.

``SeriesLog.add(c0, c1, ...)`` appends one row (column order) to ``array('d')``
columns, 8 bytes a value. Without ``spill_dir`` everything stays in memory
(short runs, tests). With it, every ``chunk_rows`` rows (60 s at 1 kHz by
default) the full chunk is handed to a writer thread that appends it to
``spill_dir`` as raw little-endian float64, one file per chunk (``000001.f64``:
column 0's rows, then column 1's, ...), next to an ``index.json`` naming the
columns; the loop only swaps in empty columns. Memory is then one chunk (about
6 MB for 13 columns), whatever the run's length.

:meth:`save_npz` writes the ``.npz`` the reports read, streaming one column at
a time from the chunk files (no second copy of the run in memory), and removes
the spill folder once the file is complete. A node killed with SIGKILL leaves
the folder: :func:`read_spill` reads every whole chunk back. A full disk stops
the spilling with one line (``failed``), and later rows are counted in
``dropped`` instead of kept: the control loop never sees the error.
"""

from __future__ import annotations

import json
import queue
import shutil
import sys
import threading
import zipfile
from array import array
from pathlib import Path

__all__ = ["SeriesLog", "read_spill"]

_BYTES = 8


class SeriesLog:
    def __init__(self, columns, *, spill_dir: str | Path | None = None, chunk_rows: int = 60_000, log=None):
        self.columns = tuple(columns)
        self._new_chunk()
        self.chunk_rows = max(1, int(chunk_rows))
        self.spill_dir = None if spill_dir is None else Path(spill_dir)
        self._log = log or (lambda line: print(line, file=sys.stderr, flush=True))
        self._chunks: list[Path] = []   # spilled (or being spilled) chunk files, in order
        self._lock = threading.Lock()    # _chunks and dropped change on both threads
        self._serial = 0                 # number of the newest chunk file
        self.dropped = 0                 # rows not kept: the spill failed (a full disk)
        self.failed: str | None = None
        self._q: queue.Queue | None = None
        self._thread: threading.Thread | None = None

    def _new_chunk(self) -> None:
        self._cols = [array("d") for _ in self.columns]
        self._appends = [c.append for c in self._cols]

    # ---- the loop's thread ----------------------------------------------------------------
    def add(self, *values: float) -> None:
        for app, v in zip(self._appends, values):
            app(v)
        if self.spill_dir is not None and len(self._cols[0]) >= self.chunk_rows:
            self._spill()

    @property
    def rows_spilled(self) -> int:
        return len(self._chunks) * self.chunk_rows

    def __len__(self) -> int:
        """Rows kept (spilled or in memory), not counting the dropped ones."""
        return self.rows_spilled + (len(self._cols[0]) if self._cols else 0)

    def _spill(self) -> None:
        cols = self._cols
        self._new_chunk()
        n = len(cols[0])
        if self.failed is not None:
            with self._lock:
                self.dropped += n
            return
        if self._thread is None:
            self._q = queue.Queue()
            self._thread = threading.Thread(target=self._writer, name="series-spill", daemon=True)
            self._thread.start()
        with self._lock:
            self._serial += 1
            path = self.spill_dir / f"{self._serial:06d}.f64"
            self._chunks.append(path)
        self._q.put((path, cols))

    # ---- the writer thread --------------------------------------------------------------------
    def _writer(self) -> None:
        while True:
            item = self._q.get()
            try:
                if item is None:
                    return
                path, cols = item
                if self.failed is not None:
                    self._lost(path, len(cols[0]))
                    continue
                try:
                    if path.name == "000001.f64":
                        path.parent.mkdir(parents=True, exist_ok=True)
                        (path.parent / "index.json").write_text(json.dumps(
                            {"columns": list(self.columns), "dtype": "<f8", "layout": "column after column",
                             "chunk_rows": self.chunk_rows}) + "\n")
                    with open(path, "wb") as f:
                        for c in cols:
                            if sys.byteorder == "big":  # array('d') is native-endian; the files are little
                                c = array("d", c)
                                c.byteswap()
                            f.write(memoryview(c))
                except OSError as e:
                    self.failed = f"{path}: {e.strerror or e}"
                    self._log(f"series: could not spill to {path.parent}: {e.strerror or e} (later rows dropped)")
                    self._lost(path, len(cols[0]))
            finally:
                self._q.task_done()

    def _lost(self, path: Path, n: int) -> None:
        try:
            path.unlink(missing_ok=True)
        except OSError:
            pass
        with self._lock:
            if path in self._chunks:
                self._chunks.remove(path)
            self.dropped += n

    def _flush(self) -> None:
        if self._q is not None:
            self._q.join()

    # ---- reading back, at exit ---------------------------------------------------------------
    def _column_parts(self, i: int):
        """Column i in order: from each spilled chunk, then the rows in memory (numpy arrays)."""
        import numpy as np

        for path in list(self._chunks):
            yield np.fromfile(path, dtype="<f8", count=self.chunk_rows, offset=i * self.chunk_rows * _BYTES)
        yield np.frombuffer(self._cols[i], dtype=np.float64)

    def arrays(self) -> dict:
        """Every column as one numpy array (the whole run in memory: for short runs and tests)."""
        import numpy as np

        self._flush()
        return {name: np.concatenate(list(self._column_parts(i))) for i, name in enumerate(self.columns)}

    def save_npz(self, path: str | Path, **extra) -> None:
        """Write ``path`` (an ``.npz`` as ``numpy.savez_compressed`` writes it: one entry per column, then
        ``extra``), one column at a time; then remove the spill folder. OSError propagates (a full disk):
        the partial file is the caller's to remove (``rt.save_or_log`` does)."""
        import numpy as np
        from numpy.lib import format as npformat

        self._flush()
        n = self.rows_spilled + (len(self._cols[0]) if self._cols else 0)
        with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
            for i, name in enumerate(self.columns):
                with zf.open(name + ".npy", "w", force_zip64=True) as f:
                    npformat.write_array_header_1_0(f, {"descr": "<f8", "fortran_order": False, "shape": (n,)})
                    for part in self._column_parts(i):
                        f.write(part.astype("<f8", copy=False).tobytes())
            for name, value in extra.items():
                with zf.open(name + ".npy", "w", force_zip64=True) as f:
                    npformat.write_array(f, np.asanyarray(value), allow_pickle=False)
        self.close()

    def close(self) -> None:
        """Stop the writer and remove the spill folder (after a save; the rows are gone otherwise)."""
        if self._thread is not None:
            self._q.put(None)
            self._thread.join(timeout=10.0)
            self._thread = None
        if self.spill_dir is not None and self.spill_dir.exists():
            shutil.rmtree(self.spill_dir, ignore_errors=True)


def read_spill(spill_dir: str | Path) -> dict:
    """What a killed node left in its spill folder: each column over the whole chunks, as numpy arrays."""
    import numpy as np

    d = Path(spill_dir)
    index = json.loads((d / "index.json").read_text())
    cols, rows = index["columns"], int(index["chunk_rows"])
    parts: list[list] = [[] for _ in cols]
    for path in sorted(d.glob("*.f64")):
        if path.stat().st_size != rows * len(cols) * _BYTES:
            break  # a chunk cut short by the kill: the whole ones before it are kept
        for i in range(len(cols)):
            parts[i].append(np.fromfile(path, dtype="<f8", count=rows, offset=i * rows * _BYTES))
    return {name: (np.concatenate(p) if p else np.zeros(0)) for name, p in zip(cols, parts)}
