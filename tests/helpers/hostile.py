"""Helpers for the hostile-input tests of issue 13 (not a test module): what a process exposes, listens on."""

from __future__ import annotations

import os
from pathlib import Path


def listening_tcp_ports(pid: int) -> set[int]:
    """TCP ports process ``pid`` holds a listening socket on (from /proc: its socket inodes in LISTEN state)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            link = os.readlink(fd)
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    ports = set()
    for table in ("tcp", "tcp6"):
        try:
            lines = Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for ln in lines:
            f = ln.split()
            if len(f) > 9 and f[3] == "0A" and f[9] in inodes:  # 0A: TCP_LISTEN
                ports.add(int(f[1].rsplit(":", 1)[1], 16))
    return ports


def threads_of(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/task"))
