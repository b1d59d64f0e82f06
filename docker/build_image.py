#!/usr/bin/env python3
"""Build the teleop-vpm image offline: a wheelhouse from the host, then ``docker build``.

    python3 docker/build_image.py [--tag teleop-vpm:latest] [--base python:3.11-slim] [--no-wheelhouse]

(``make image`` runs this with the project's venv; ``tests/nodes/test_compose.py``
runs the same.) Steps:

1. **Wheelhouse** (``wheelhouse/``): ``pip wheel -w wheelhouse . setuptools wheel``
   (the project's own wheel then removed: the image builds it from the
   sources) with the host's Python, so the image installs with ``pip install
   --no-index --find-links`` and needs no package index (as air-gapped robot
   computers are provisioned). Rebuilt only when ``pyproject.toml`` changed.
   The wheels are for the host's Python, so it must be the image's: 3.11.
2. **Base image**: ``--base`` if the engine has it or can pull it; otherwise
   an offline Debian bookworm base (``--offline-base``, default
   ``teleop-vpm-base:bookworm``): ``debootstrap --variant=minbase
   --include=python3,python3-venv bookworm DIR MIRROR`` from the Debian mirror
   apt already uses (read from ``/etc/apt/sources.list*``), then
   ``tar -C DIR -c . | docker import - NAME``. Made once: an existing image of
   that name is reused. Bookworm's python3 is 3.11, as the wheelhouse.
3. ``docker build --build-arg BASE=... -t TAG .``

Prints one ``build_image: ...`` line per step with its time, and at the end a
JSON line ``{"wheelhouse_s": ..., "base_s": ..., "build_s": ..., "base": ...}``.
Errors are one line on stderr, exit status 1.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_BASE = "python:3.11-slim"
OFFLINE_BASE = "teleop-vpm-base:bookworm"
SUITE = "bookworm"  # its python3 is 3.11
IMAGE_PYTHON = (3, 11)
FALLBACK_MIRROR = "http://deb.debian.org/debian"


class BuildError(Exception):
    """One line for the user."""


def log(msg: str) -> None:
    print(f"build_image: {msg}", flush=True)


def _run(cmd, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, **kw)


def docker_ok() -> bool:
    return shutil.which("docker") is not None and _run(["docker", "info"], capture_output=True).returncode == 0


def have_image(name: str) -> bool:
    return _run(["docker", "image", "inspect", name], capture_output=True).returncode == 0


def apt_mirror(etc: Path = Path("/etc/apt")) -> str | None:
    """The URI of the first Debian source with suite ``bookworm`` and component ``main`` in
    ``sources.list`` / ``sources.list.d/*.list`` (one-line) or ``*.sources`` (deb822); None if none."""
    files = [etc / "sources.list"] + sorted((etc / "sources.list.d").glob("*.list")) \
        + sorted((etc / "sources.list.d").glob("*.sources"))
    for f in files:
        try:
            text = f.read_text(errors="replace")
        except OSError:
            continue
        if f.suffix == ".sources":
            for stanza in text.split("\n\n"):
                fields: dict[str, str] = {}
                for ln in stanza.splitlines():
                    if ln.startswith("#") or ":" not in ln or ln[:1].isspace():
                        continue
                    k, v = ln.split(":", 1)
                    fields[k.strip().lower()] = v.strip()
                if "deb" in fields.get("types", "").split() and SUITE in fields.get("suites", "").split() \
                        and "main" in fields.get("components", "").split() and fields.get("uris"):
                    return fields["uris"].split()[0]
        else:
            for ln in text.splitlines():
                parts = ln.split("#", 1)[0].split()
                if len(parts) >= 4 and parts[0] == "deb":
                    rest = parts[1:]
                    if rest[0].startswith("["):  # options: [arch=amd64 signed-by=...]
                        while rest and not rest[0].endswith("]"):
                            rest = rest[1:]
                        rest = rest[1:]
                    if len(rest) >= 3 and rest[1] == SUITE and "main" in rest[2:]:
                        return rest[0]
    return None


def build_wheelhouse(python: str, wheelhouse: Path) -> bool:
    """Returns True if it (re)built, False if the existing one matches pyproject.toml."""
    r = _run([python, "-c", "import sys; print('%d.%d' % sys.version_info[:2])"], capture_output=True, text=True)
    got = r.stdout.strip()
    want = "%d.%d" % IMAGE_PYTHON
    if r.returncode != 0 or got != want:
        raise BuildError(f"the wheelhouse holds wheels for the host's Python ({python}: {got or 'failed'}); the image "
                         f"runs {want}: use a {want} interpreter (--python) or --no-wheelhouse (needs a package index)")
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    stamp = wheelhouse / ".pyproject.sha256"
    if stamp.is_file() and stamp.read_text().strip() == digest and any(wheelhouse.glob("*.whl")):
        return False
    wheelhouse.mkdir(parents=True, exist_ok=True)
    # the project's dependencies and its build back-end (setuptools, wheel: pip builds the project from source
    # in the image, in an isolated environment filled from the wheelhouse too)
    r = _run([python, "-m", "pip", "wheel", "--quiet", "--disable-pip-version-check", "-w", str(wheelhouse),
              ".", "setuptools>=77", "wheel"], cwd=ROOT, capture_output=True, text=True)
    if r.returncode != 0:
        tail = (r.stderr or r.stdout).strip().splitlines()
        raise BuildError(f"pip wheel failed: {tail[-1] if tail else r.returncode}")
    for own in wheelhouse.glob("teleop_vpm-*.whl"):  # the image builds the project from its sources; without it
        own.unlink()                                  # the wheelhouse (and the image's layer of it) stays the same
    stamp.write_text(digest + "\n")
    return True


def build_offline_base(name: str, mirror: str | None = None) -> None:
    if os.geteuid() != 0:
        raise BuildError(f"the base image cannot be pulled and {name} does not exist; making it with debootstrap "
                         "needs root")
    if shutil.which("debootstrap") is None:
        raise BuildError(f"the base image cannot be pulled and {name} does not exist; making it needs debootstrap "
                         "(apt-get install debootstrap)")
    mirror = mirror or apt_mirror() or FALLBACK_MIRROR
    log(f"making the offline base {name}: debootstrap --variant=minbase {SUITE} from {mirror}")
    with tempfile.TemporaryDirectory(prefix="teleop-base-", dir="/var/tmp") as tmp:
        root = Path(tmp) / "rootfs"
        r = _run(["debootstrap", "--variant=minbase", "--include=python3,python3-venv", SUITE, str(root), mirror],
                 capture_output=True, text=True)
        if r.returncode != 0:
            tail = (r.stdout + r.stderr).strip().splitlines()
            raise BuildError(f"debootstrap failed: {tail[-1] if tail else r.returncode}")
        for junk in ("var/cache/apt/archives", "var/lib/apt/lists"):  # downloaded .debs and indexes: not needed
            d = root / junk
            for p in d.glob("*"):
                if p.is_file():
                    p.unlink()
        tar = subprocess.Popen(["tar", "-C", str(root), "-c", "."], stdout=subprocess.PIPE)
        imp = _run(["docker", "import", "-", name], stdin=tar.stdout, capture_output=True, text=True)
        tar.stdout.close()
        if tar.wait() != 0 or imp.returncode != 0:
            raise BuildError(f"docker import of the base failed: {imp.stderr.strip()[-300:]}")
    want = "%d.%d" % IMAGE_PYTHON
    r = _run(["docker", "run", "--rm", name, "python3", "-c", "import sys, venv; print('%d.%d' % sys.version_info[:2])"],
             capture_output=True, text=True)
    if r.returncode != 0 or r.stdout.strip() != want:
        raise BuildError(f"the offline base {name} has no usable python3 {want}: {(r.stdout + r.stderr).strip()[-200:]}")


def choose_base(base: str, offline: str) -> tuple[str, bool]:
    """(image to build FROM, whether an offline base was made now)."""
    if have_image(base):
        return base, False
    if _run(["docker", "pull", "--quiet", base], capture_output=True).returncode == 0:
        return base, False
    log(f"{base} cannot be pulled (no registry access?): using the offline Debian base {offline}")
    if have_image(offline):
        return offline, False
    build_offline_base(offline)
    return offline, True


def build(tag: str, base: str, offline: str, *, python: str, wheelhouse: Path | None) -> dict:
    if not docker_ok():
        raise BuildError("no Docker engine answers (docker info failed): start dockerd")
    out: dict = {}
    t0 = time.monotonic()
    if wheelhouse is not None:
        rebuilt = build_wheelhouse(python, wheelhouse)
        out["wheelhouse_s"] = round(time.monotonic() - t0, 1)
        log(f"wheelhouse {wheelhouse} {'built' if rebuilt else 'up to date'} ({out['wheelhouse_s']} s)")
    elif (ROOT / "wheelhouse").exists():
        raise BuildError("--no-wheelhouse, but wheelhouse/ exists and the Dockerfile would use it: remove it first")
    t1 = time.monotonic()
    chosen, made = choose_base(base, offline)
    out["base"], out["base_made"] = chosen, made
    out["base_s"] = round(time.monotonic() - t1, 1)
    log(f"base {chosen} ({'made' if made else 'present'}, {out['base_s']} s)")
    t2 = time.monotonic()
    env = dict(os.environ)
    if shutil.which("docker-buildx") is None and not Path("/usr/libexec/docker/cli-plugins/docker-buildx").exists():
        env.setdefault("DOCKER_BUILDKIT", "0")  # no buildx plugin: the classic builder (it warns, and works)
    r = _run(["docker", "build", "--quiet", "--build-arg", f"BASE={chosen}", "-t", tag, "."], cwd=ROOT, env=env,
             capture_output=True, text=True)
    if r.returncode != 0:
        tail = [ln for ln in (r.stdout + r.stderr).strip().splitlines() if "DEPRECATED" not in ln]
        raise BuildError("docker build failed: " + " | ".join(tail[-4:]))
    out["build_s"] = round(time.monotonic() - t2, 1)
    out["tag"] = tag
    log(f"image {tag} built from {chosen} ({out['build_s']} s)")
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="docker/build_image.py", description=__doc__.split("\n\n")[0])
    p.add_argument("--tag", default="teleop-vpm:latest")
    p.add_argument("--base", default=DEFAULT_BASE, help=f"base image when it can be had (default {DEFAULT_BASE})")
    p.add_argument("--offline-base", default=OFFLINE_BASE,
                   help=f"name of the debootstrapped base otherwise (default {OFFLINE_BASE}; made once)")
    p.add_argument("--python", default=sys.executable, help="interpreter that builds the wheelhouse (3.11)")
    p.add_argument("--no-wheelhouse", action="store_true", help="let the image install from the package index")
    args = p.parse_args(argv)
    try:
        out = build(args.tag, args.base, args.offline_base, python=args.python,
                    wheelhouse=None if args.no_wheelhouse else ROOT / "wheelhouse")
    except BuildError as e:
        print(f"build_image: error: {e}", file=sys.stderr)
        return 1
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
