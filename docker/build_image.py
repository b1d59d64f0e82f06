#!/usr/bin/env python3
"""Build the teleop-vpm image offline: a wheelhouse from the host, then ``docker build``.

    python3 docker/build_image.py [--tag teleop-vpm:latest] [--base python:3.11-slim] [--no-wheelhouse]

(``make image`` runs this with the project's venv; ``tests/nodes/test_compose.py``
runs the same.) Steps:

1. **Wheelhouse** (``wheelhouse/``): ``pip wheel -w wheelhouse . pip`` with
   the host's Python: the dependencies and pip, so the image installs with
   ``pip install --no-index --find-links`` and needs no package index (as
   air-gapped robot computers are provisioned). Rebuilt only when
   ``pyproject.toml`` changed. The project's own wheel, built from the sources
   by the same ``pip wheel`` (or by ``pip wheel --no-deps`` when the
   wheelhouse is up to date) with a fixed ``SOURCE_DATE_EPOCH`` (the same
   sources give the same bytes, so Docker's cache holds), goes to ``dist/``:
   its own layer, and no build back-end in the image. The wheels are for the
   host's Python, so it must be the image's: 3.11.
2. **Base image**: ``--base`` if the engine has it or can pull it; otherwise
   an offline Debian bookworm base (``--offline-base``, default
   ``teleop-vpm-base:bookworm``) from the Debian mirror apt already uses (read
   from ``/etc/apt/sources.list*``): ``mmdebstrap --variant=minbase
   --include=python3,python3-venv bookworm - MIRROR | docker import - NAME``
   (apt's downloads, dpkg's unsafe-io, no docs, man pages or locales: 36 s
   against debootstrap's 49 s here, bench/bench_image_base.py), or, without mmdebstrap, ``debootstrap`` the
   same into a folder, then ``tar -C DIR -c . | docker import - NAME``. Made
   once: an existing image of that name is reused. Bookworm's python3 is 3.11,
   as the wheelhouse.
3. ``docker build --build-arg BASE=... -t TAG .``

Prints one ``build_image: ...`` line per step with its time, and at the end a
JSON line ``{"wheelhouse_s": ..., "base_s": ..., "build_s": ..., "base": ...}``
(``base_tool``: mmdebstrap or debootstrap when the base was made).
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
# dpkg inside mmdebstrap: no fsync per file (the tree is thrown away if it fails), and none of what the nodes never
# read (documentation, man pages, translations): 173 MB instead of 217 MB, and less to unpack and import
MMDEBSTRAP_DPKG = ["force-unsafe-io", "path-exclude=/usr/share/man/*", "path-exclude=/usr/share/locale/*",
                   "path-include=/usr/share/locale/locale.alias", "path-exclude=/usr/share/doc/*",
                   "path-include=/usr/share/doc/*/copyright"]
# the project's wheel from the same sources is the same bytes (zip timestamps), so the image's layer of it is reused
WHEEL_EPOCH = "315532800"  # 1980-01-01, the earliest a zip can say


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


def _pip_wheel(python: str, dest: Path, *args: str) -> None:
    env = dict(os.environ, SOURCE_DATE_EPOCH=WHEEL_EPOCH)
    # setuptools' scratch folder: a module deleted from the sources would stay in build/lib and in the wheel
    shutil.rmtree(ROOT / "build", ignore_errors=True)
    r = _run([python, "-m", "pip", "wheel", "--quiet", "--disable-pip-version-check", "-w", str(dest), *args],
             cwd=ROOT, capture_output=True, text=True, env=env)
    if r.returncode != 0:
        tail = (r.stderr or r.stdout).strip().splitlines()
        raise BuildError(f"pip wheel failed: {tail[-1] if tail else r.returncode}")


def build_wheelhouse(python: str, wheelhouse: Path, dist: Path) -> bool:
    """The dependencies' wheels (and pip's) in ``wheelhouse``, the project's own wheel alone in ``dist``.
    Returns True if the wheelhouse was (re)built, False if the existing one matches pyproject.toml."""
    r = _run([python, "-c", "import sys; print('%d.%d' % sys.version_info[:2])"], capture_output=True, text=True)
    got = r.stdout.strip()
    want = "%d.%d" % IMAGE_PYTHON
    if r.returncode != 0 or got != want:
        raise BuildError(f"the wheelhouse holds wheels for the host's Python ({python}: {got or 'failed'}); the image "
                         f"runs {want}: use a {want} interpreter (--python) or --no-wheelhouse (needs a package index)")
    digest = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    stamp = wheelhouse / ".pyproject.sha256"
    for old in dist.glob("teleop_vpm-*.whl"):
        old.unlink()
    if stamp.is_file() and stamp.read_text().strip() == digest and any(wheelhouse.glob("pip-*.whl")):
        _pip_wheel(python, dist, "--no-deps", ".")
        return False
    wheelhouse.mkdir(parents=True, exist_ok=True)
    for old in wheelhouse.glob("*.whl"):  # wheels of dependencies dropped from pyproject.toml go too
        old.unlink()
    # the project's dependencies and pip (the image runs pip from its wheel: no ensurepip, no setuptools there)
    _pip_wheel(python, wheelhouse, ".", "pip")
    dist.mkdir(parents=True, exist_ok=True)
    for own in wheelhouse.glob("teleop_vpm-*.whl"):  # in dist/: without it the wheelhouse (and the image's layer
        own.replace(dist / own.name)                  # of it) stays the same when only the sources change
    stamp.write_text(digest + "\n")
    return True


def scratch_dir(candidates=("/dev/shm", "/var/tmp"), need_bytes: int = 1 << 30) -> str:
    """Where the rootfs is put together: a tmpfs when there is one with room, exec allowed (the tools chroot into
    it): the base is ~250 MB of small files that are unpacked, configured and then thrown away, and on a disk
    other work also writes to that I/O doubled mmdebstrap's time (70 s against 36 s in RAM, same minutes)."""
    for d in candidates:
        try:
            st = os.statvfs(d)
        except OSError:
            continue
        if st.f_bavail * st.f_frsize >= need_bytes and not st.f_flag & os.ST_NOEXEC and os.access(d, os.W_OK):
            return d
    return tempfile.gettempdir()


def base_tool() -> str | None:
    """mmdebstrap when installed (faster), else debootstrap, else None."""
    for tool in ("mmdebstrap", "debootstrap"):
        if shutil.which(tool) is not None:
            return tool
    return None


def mmdebstrap_cmd(mirror: str) -> list[str]:
    """The rootfs as a tarball on stdout, for ``docker import -``."""
    return ["mmdebstrap", "--variant=minbase", "--include=python3,python3-venv", "--format=tar", "--quiet",
            *(f"--dpkgopt={o}" for o in MMDEBSTRAP_DPKG), SUITE, "-", mirror]


def build_offline_base(name: str, mirror: str | None = None, tool: str | None = None) -> str:
    """Makes the base image ``name``; returns the tool that made it."""
    tool = tool or base_tool()
    if os.geteuid() != 0:
        raise BuildError(f"the base image cannot be pulled and {name} does not exist; making it with "
                         f"{tool or 'mmdebstrap or debootstrap'} needs root")
    if tool is None:
        raise BuildError(f"the base image cannot be pulled and {name} does not exist; making it needs mmdebstrap "
                         "or debootstrap (apt-get install mmdebstrap)")
    mirror = mirror or apt_mirror() or FALLBACK_MIRROR
    log(f"making the offline base {name}: {tool} --variant=minbase {SUITE} from {mirror}")
    if tool == "mmdebstrap":
        _import_mmdebstrap(name, mirror)
    else:
        _import_debootstrap(name, mirror)
    want = "%d.%d" % IMAGE_PYTHON
    r = _run(["docker", "run", "--rm", name, "python3", "-c", "import sys, venv; print('%d.%d' % sys.version_info[:2])"],
             capture_output=True, text=True)
    if r.returncode != 0 or r.stdout.strip() != want:
        raise BuildError(f"the offline base {name} has no usable python3 {want}: {(r.stdout + r.stderr).strip()[-200:]}")
    return tool


def _import_mmdebstrap(name: str, mirror: str) -> None:
    with tempfile.TemporaryFile(mode="w+") as err:
        mm = subprocess.Popen(mmdebstrap_cmd(mirror), stdout=subprocess.PIPE, stderr=err,
                              env=dict(os.environ, TMPDIR=scratch_dir()))
        imp = _run(["docker", "import", "-", name], stdin=mm.stdout, capture_output=True, text=True)
        mm.stdout.close()
        rc = mm.wait()
        if rc != 0:
            if imp.returncode == 0:  # a cut tarball must not stay as the base
                _run(["docker", "rmi", name], capture_output=True)
            err.seek(0)
            tail = err.read().strip().splitlines()
            raise BuildError(f"mmdebstrap failed: {tail[-1] if tail else rc}")
    if imp.returncode != 0:
        raise BuildError(f"docker import of the base failed: {imp.stderr.strip()[-300:]}")


def _import_debootstrap(name: str, mirror: str) -> None:
    with tempfile.TemporaryDirectory(prefix="teleop-base-", dir=scratch_dir()) as tmp:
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


def choose_base(base: str, offline: str, tool: str | None = None) -> tuple[str, str | None]:
    """(image to build FROM, the tool that made the offline base now, or None)."""
    if have_image(base):
        return base, None
    if _run(["docker", "pull", "--quiet", base], capture_output=True).returncode == 0:
        return base, None
    log(f"{base} cannot be pulled (no registry access?): using the offline Debian base {offline}")
    if have_image(offline):
        return offline, None
    return offline, build_offline_base(offline, tool=tool)


def build(tag: str, base: str, offline: str, *, python: str, wheelhouse: Path | None,
          dist: Path = ROOT / "dist", tool: str | None = None) -> dict:
    if not docker_ok():
        raise BuildError("no Docker engine answers (docker info failed): start dockerd")
    out: dict = {}
    t0 = time.monotonic()
    if wheelhouse is not None:
        rebuilt = build_wheelhouse(python, wheelhouse, dist)
        out["wheelhouse_s"] = round(time.monotonic() - t0, 1)
        log(f"wheelhouse {wheelhouse} {'built' if rebuilt else 'up to date'}, the project's wheel in {dist} "
            f"({out['wheelhouse_s']} s)")
    else:
        for there in (ROOT / "wheelhouse", dist):
            if there.exists():
                raise BuildError(f"--no-wheelhouse, but {there.name}/ exists and the Dockerfile would use it: "
                                 "remove it first")
    t1 = time.monotonic()
    chosen, made_by = choose_base(base, offline, tool)
    out["base"], out["base_made"] = chosen, made_by is not None
    if made_by:
        out["base_tool"] = made_by
    out["base_s"] = round(time.monotonic() - t1, 1)
    log(f"base {chosen} ({'made by ' + made_by if made_by else 'present'}, {out['base_s']} s)")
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
    p.add_argument("--base-tool", choices=["mmdebstrap", "debootstrap"],
                   help="what makes the offline base (default: mmdebstrap when installed, else debootstrap)")
    p.add_argument("--python", default=sys.executable, help="interpreter that builds the wheelhouse (3.11)")
    p.add_argument("--no-wheelhouse", action="store_true", help="let the image install from the package index")
    args = p.parse_args(argv)
    try:
        out = build(args.tag, args.base, args.offline_base, python=args.python,
                    wheelhouse=None if args.no_wheelhouse else ROOT / "wheelhouse", tool=args.base_tool)
    except BuildError as e:
        print(f"build_image: error: {e}", file=sys.stderr)
        return 1
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
