"""Who may talk to the operator console, and how much of it one client may hold (issue 13, items 7 and 11).

Imperative shell, used by :mod:`master.console`'s HTTP server; plain data and
checks, no socket of its own.

* **Host allow-list.** Every request's ``Host`` must be one the console is
  really reached by: on a loopback address ``127.0.0.1:PORT``,
  ``localhost:PORT``, ``[::1]:PORT`` (as before); on any other address that
  address with the port, plus every ``--console-allow-host NAME[:PORT]``. A
  page from elsewhere that rebinds its own DNS name to the console's address
  (DNS rebinding) sends its own name as Host: refused (421). A wildcard bind
  (``0.0.0.0``, ``::``) has no name of its own: it needs at least one
  ``--console-allow-host`` or the console refuses to start.
* **Origin** of a POST, when the browser sends one, must be ``http://`` +
  an allowed host -- compared with the allow-list, never with the request's
  own ``Host`` (which the attacker's page chooses).
* **Token.** Beyond loopback every request needs the console's token, as
  the ``X-Teleop-Token`` header or the ``token`` query parameter (the page
  reads it from its own URL, which the master prints at start, and sends it
  on every request it makes). The token is ``$TELEOP_CONSOLE_TOKEN`` if set,
  else 24 random bytes made at start. On loopback no token is needed unless
  ``$TELEOP_CONSOLE_TOKEN`` sets one.
* **Bounded costs.** At most ``max_streams`` (8) SSE and 8 MJPEG streams at
  once (the next gets 503: each stream is a thread that wakes 25 times a
  second, and 100 of them made the master's loop miss periods); at most
  ``max_connections`` (32) connections at once (more are closed unanswered);
  every connection's socket has an idle timeout (``IDLE_TIMEOUT_S``), so an
  idle or stalled client frees its thread.
"""

from __future__ import annotations

import hmac
import ipaddress
import os
import secrets
import threading
from urllib.parse import parse_qs

__all__ = ["ConsoleGuard", "IDLE_TIMEOUT_S", "is_loopback"]

IDLE_TIMEOUT_S = 10.0   # a connection that sends nothing (or reads nothing) for this long is closed
MAX_STREAMS = 8         # SSE streams at once (and as many MJPEG streams)
MAX_CONNECTIONS = 32    # connections (threads) at once, streams included
TOKEN_ENV = "TELEOP_CONSOLE_TOKEN"
TOKEN_HEADER = "X-Teleop-Token"


def is_loopback(addr: str) -> bool:
    try:
        return ipaddress.ip_address(addr.strip("[]")).is_loopback
    except ValueError:
        return addr == "localhost"


def _host(addr: str) -> str:
    return f"[{addr}]" if ":" in addr and not addr.startswith("[") else addr


class ConsoleGuard:
    """The checks of the module's docstring for a console bound to ``bind``:``port``."""

    def __init__(self, bind: str, port: int, *, allow_hosts=(), token: str | None = None, env=None,
                 max_streams: int = MAX_STREAMS, max_connections: int = MAX_CONNECTIONS):
        env = os.environ if env is None else env
        self.loopback = is_loopback(bind)
        token = token if token is not None else (env.get(TOKEN_ENV) or None)
        self.token_generated = False
        if token is None and not self.loopback:
            token, self.token_generated = secrets.token_urlsafe(24), True
        if token is not None and (len(token) < 16 or not token.isascii() or not token.isprintable()
                                  or any(c in token for c in " &?#%+/\"'<>")):
            raise ValueError(f"${TOKEN_ENV} must be 16+ characters of [A-Za-z0-9_-.~] (got {len(token)} characters)")
        self.token = token
        hosts: set[str] = set()
        if self.loopback:
            hosts |= {f"{h}:{port}" for h in ("127.0.0.1", "localhost", "[::1]")}
        if bind not in ("0.0.0.0", "::", "[::]", ""):
            hosts.add(f"{_host(bind)}:{port}")
        for h in allow_hosts:
            h = h.strip().lower()
            if not h or any(c in h for c in "/ @?#"):
                raise ValueError(f"--console-allow-host {h!r}: expected NAME or NAME:PORT")
            hosts.add(h if (h.rsplit(":", 1)[-1].isdigit() and not h.endswith("]")) else f"{_host(h)}:{port}")
        if not hosts:
            raise ValueError(f"--console-bind {bind} listens on every address: name what the page is reached by "
                             "with --console-allow-host NAME (repeatable)")
        self.hosts = frozenset(hosts)
        self.origins = frozenset(f"http://{h}" for h in hosts)
        self.max_streams = int(max_streams)
        self.max_connections = int(max_connections)
        self._lock = threading.Lock()
        self.streams = {"sse": 0, "mjpeg": 0}
        self.connections = 0
        self.refused = {"host": 0, "token": 0, "origin": 0, "streams": 0, "connections": 0}

    # ---- per request
    def host_ok(self, host: str | None) -> bool:
        return (host or "").lower() in self.hosts

    def origin_ok(self, origin: str | None) -> bool:
        """A POST's Origin (None: not sent, as by curl) against the allow-list."""
        return origin is None or origin.lower() in self.origins

    def token_ok(self, headers, path: str) -> bool:
        if self.token is None:
            return True
        got = headers.get(TOKEN_HEADER)
        if got is None and "?" in path:
            got = (parse_qs(path.split("?", 1)[1]).get("token") or [None])[0]
        return got is not None and hmac.compare_digest(got.encode(), self.token.encode())

    def check(self, headers, path: str) -> tuple[int, bytes] | None:
        """None if the request may go on, else (status, body) to refuse it with."""
        if not self.host_ok(headers.get("Host")):
            self.refused["host"] += 1
            return 421, b"unexpected Host header\n"
        if not self.token_ok(headers, path):
            self.refused["token"] += 1
            return 401, b"token required (the URL the master printed at start)\n"
        return None

    def url(self, base: str) -> str:
        return base + (f"?token={self.token}" if self.token is not None else "")

    # ---- bounded costs
    def open_stream(self, kind: str) -> bool:
        with self._lock:
            if self.streams[kind] >= self.max_streams:
                self.refused["streams"] += 1
                return False
            self.streams[kind] += 1
            return True

    def close_stream(self, kind: str) -> None:
        with self._lock:
            self.streams[kind] -= 1

    def open_connection(self) -> bool:
        with self._lock:
            if self.connections >= self.max_connections:
                self.refused["connections"] += 1
                return False
            self.connections += 1
            return True

    def close_connection(self) -> None:
        with self._lock:
            self.connections -= 1

    def summary(self) -> dict:
        with self._lock:
            return {"token": self.token is not None, "hosts": sorted(self.hosts), "streams": dict(self.streams),
                    "connections": self.connections, "refused": dict(self.refused)}
