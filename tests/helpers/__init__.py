"""Test helpers: process fixtures (``nodes``), fault injection (``faults``), synthetic records (``csvgen``)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TEELOP = ROOT / ".venv" / "bin" / "teleop"


def teleop_captured(argv: list[str]) -> tuple[int, str, str]:
    """``teleop ARGV`` through its own entry point in the calling process (a worker's: picklable by name), as
    (exit status, stdout, stderr)."""
    import contextlib
    import io

    from common.app.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()
