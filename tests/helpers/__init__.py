"""Test helpers: process fixtures (``nodes``), fault injection (``faults``), synthetic records (``csvgen``)."""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TEELOP = ROOT / ".venv" / "bin" / "teleop"
