"""compose.yaml, compose.mtls.yaml and the Dockerfile: parsed, and run for real.

Without an engine: the compose files parse (with PyYAML when it is
installed, else with the small block-YAML reader below, which understands
exactly the subset the files use and fails loudly on anything else), their
three services run the image's ``teleop`` entry point with flags the CLI
accepts, and their endpoints chain slave <- netem <- master, so the master
reaches the slave only through netem. Each compose found here accepts both
files and resolves their commands as this file reads them (``compose config``,
about 1 s): compose v2 (a ``docker compose`` plugin, or the static binary of
the test extra's compose-go package, found by import) and v1 (Debian's
docker-compose 1.29 on PATH, which ``make test`` installs when root).

With a Docker engine (``dockerd`` is started here when it is installed, we
are root and none runs, and stopped afterwards; ``make test`` installs
Debian's docker.io, docker-compose and mmdebstrap when root): the image is
built once per session as ``make image`` builds it (docker/build_image.py:
wheelhouse and the project's wheel from this venv and its sources, the offline
Debian base when python:3.11-slim cannot be pulled), the
three containers run a short scenario with ``compose up``, plain on compose v2
and over mutual TLS with access control on v1 (each on the other when only one
is here; ``TELEOP_TEST_COMPOSE=v1`` or ``v2`` runs both on that one), and the report of each
(``teleop demo --report-only``) agrees with ``teleop demo`` on the same
scenario. Time: 2-4 min with the base image made (2 compose runs of 25 s
and the `teleop demo` run they are compared with, which the demo's own test
in test_nodes.py shares; start-up and reports; a run whose loops missed
> 20 % of their periods is repeated once); the first time on a machine add 0.5-1.5 min for the base
(mmdebstrap; debootstrap 1-4 min) and 15-25 s for the image (docs/performance.md).
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from common.app.cli import build_parser
from tests.helpers.nodes import DEMO_DELAY_S, DEMO_DURATION_S, robot_id, run_demo

ROOT = Path(__file__).resolve().parents[2]


def _scalar(text: str):
    text = text.strip()
    if text.startswith("[") or text.startswith("{") or text.startswith('"'):
        return json.loads(text)  # flow collections and double-quoted strings: JSON syntax
    if text.startswith("'") and text.endswith("'"):
        return text[1:-1].replace("''", "'")
    if re.fullmatch(r"-?\d+", text):
        return int(text)
    if text in ("true", "false"):
        return text == "true"
    if text in ("null", "~", ""):
        return None
    if text[0] in "&*!|>%@`":
        raise ValueError(f"YAML feature not supported by this reader: {text!r}")
    return text


def read_block_yaml(text: str):
    """Block mappings and sequences by indentation, JSON-style flow values, comments."""
    lines = []
    for raw in text.splitlines():
        s = raw.split(" #")[0].rstrip() if not raw.lstrip().startswith("#") else ""
        if s.strip():
            lines.append((len(s) - len(s.lstrip(" ")), s.strip()))
    pos = 0

    def block(indent: int):
        nonlocal pos
        if pos >= len(lines):
            return None
        if lines[pos][1].startswith("- "):
            out = []
            while pos < len(lines) and lines[pos][0] == indent and lines[pos][1].startswith("- "):
                item = lines[pos][1][2:]
                pos += 1
                if re.match(r"^[\w.-]+:(\s|$)", item):
                    raise ValueError("maps inside sequences are not used in compose.yaml")
                out.append(_scalar(item))
            return out
        out = {}
        while pos < len(lines) and lines[pos][0] == indent:
            m = re.match(r"^([\w.-]+):(?:\s+(.*))?$", lines[pos][1])
            if not m:
                raise ValueError(f"cannot read line {lines[pos][1]!r}")
            key, rest = m.group(1), m.group(2)
            pos += 1
            if key in out:
                raise ValueError(f"duplicate key {key!r}")
            if rest is not None and rest != "":
                out[key] = _scalar(rest)
            elif pos < len(lines) and lines[pos][0] > indent:
                out[key] = block(lines[pos][0])
            elif pos < len(lines) and lines[pos][0] == indent and lines[pos][1].startswith("- "):
                out[key] = block(indent)
            else:
                out[key] = None
        return out

    doc = block(0)
    if pos != len(lines):
        raise ValueError(f"unexpected indentation at {lines[pos][1]!r}")
    return doc


def interpolate(value, env: dict | None = None):
    """Compose's ``${VAR:-default}`` / ``${VAR}`` in every string of ``value`` (env: {} = the defaults)."""
    env = {} if env is None else env
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if isinstance(value, str):
        def sub(m):
            name, default = m.group(1), m.group(3)
            if env.get(name):
                return env[name]
            if default is None:
                raise ValueError(f"${{{name}}} has no default")
            return default
        return re.sub(r"\$\{(\w+)(:-([^}]*))?\}", sub, value)
    return value


def load_compose(name: str = "compose.yaml", env: dict | None = None) -> dict:
    text = (ROOT / name).read_text()
    mine = read_block_yaml(text)
    try:
        import yaml
    except ImportError:
        return interpolate(mine, env)
    theirs = yaml.safe_load(text)
    assert theirs == mine  # the small reader and PyYAML agree on this file
    return interpolate(theirs, env)


COMPOSE_FILES = ["compose.yaml", "compose.mtls.yaml"]


@pytest.mark.parametrize("name", COMPOSE_FILES)
def test_compose_file_parses_into_slave_netem_and_master_services(name):
    doc = load_compose(name)
    assert set(doc) == {"services"}  # no top-level name: (Debian's docker-compose 1.29 refuses it), no version:
    assert set(doc["services"]) == {"slave", "netem", "master"}
    for svc_name, svc in doc["services"].items():
        assert isinstance(svc["command"], list) and svc["command"][0] == svc_name
        assert svc["image"] == "teleop-vpm:latest"
        assert svc.get("stop_signal") == "SIGINT"  # the nodes stop cleanly on it
    assert doc["services"]["netem"]["depends_on"] == {"slave": {"condition": "service_healthy"}}
    assert doc["services"]["master"]["depends_on"] == {"netem": {"condition": "service_healthy"}}
    if name == "compose.yaml":
        assert doc["services"]["slave"]["build"] == {"context": ".", "args": {"BASE": "python:3.11-slim"}}


@pytest.mark.parametrize("name", COMPOSE_FILES)
@pytest.mark.parametrize("service", ["slave", "netem", "master"])
def test_each_compose_service_runs_a_teleop_command_the_cli_accepts(name, service):
    argv = load_compose(name)["services"][service]["command"]
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse refuses unknown flags or bad values this way
        pytest.fail(f"teleop {' '.join(argv)} is refused by the CLI (exit {e.code})")
    assert args.command == service and callable(args._run)
    assert args.record == "/out/recording"


def test_compose_endpoints_chain_master_to_netem_to_slave_with_the_demo_defaults():
    svcs = load_compose()["services"]
    p = build_parser()
    slave = p.parse_args(svcs["slave"]["command"])
    netem = p.parse_args(svcs["netem"]["command"])
    master = p.parse_args(svcs["master"]["command"])
    assert slave.listen == ["tcp/0.0.0.0:7447"] and slave.connect == [] and not slave.scout
    assert netem.slave_connect == ["tcp/slave:7447"] and netem.master_listen == ["tcp/0.0.0.0:7448"]
    assert master.connect == ["tcp/netem:7448"] and not master.scout
    # the demo's defaults
    from common.app.demo import add_arguments
    import argparse
    demo = argparse.ArgumentParser()
    add_arguments(demo)
    d = demo.parse_args([])
    assert netem.delay == d.delay and master.duration == d.duration
    assert master.scenario == slave.scenario == d.scenario
    assert slave.robot == netem.robot == master.robot
    assert slave.frames == d.frames and master.wait_for_vision == 2 * d.delay + 10  # as teleop demo's camera hold


def test_mtls_compose_runs_every_node_on_its_own_certificate_and_the_tls_endpoints():
    svcs = load_compose("compose.mtls.yaml")["services"]
    p = build_parser()
    slave = p.parse_args(svcs["slave"]["command"])
    netem = p.parse_args(svcs["netem"]["command"])
    master = p.parse_args(svcs["master"]["command"])
    assert slave.zenoh_config == "/certs/slave-netem.json5" and not slave.listen and not slave.connect
    assert (netem.slave_zenoh_config, netem.master_zenoh_config) == ("/certs/netem-slave.json5",
                                                                     "/certs/netem-master.json5")
    assert master.zenoh_config == "/certs/master-netem.json5" and master.connect == ["tls/netem:7448"]
    for svc in svcs.values():
        assert any(v.endswith(":/certs:ro") for v in svc["volumes"])  # mounted read-only


def test_compose_settings_come_from_the_environment():
    env = {"TELEOP_DELAY": "1", "TELEOP_DURATION": "20", "TELEOP_FRAMES": "0", "TELEOP_VISION_WAIT": "0",
           "TELEOP_OUT": "/tmp/x"}
    svcs = load_compose("compose.yaml", env)["services"]
    p = build_parser()
    assert p.parse_args(svcs["netem"]["command"]).delay == 1.0
    m = p.parse_args(svcs["master"]["command"])
    assert m.duration == 20.0 and m.wait_for_vision == 0.0
    assert p.parse_args(svcs["slave"]["command"]).frames == 0.0
    assert svcs["slave"]["volumes"] == ["/tmp/x:/out"]


def test_dockerfile_takes_the_base_as_an_argument_and_installs_from_a_wheelhouse_when_there_is_one():
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^ARG BASE=python:3\.11-slim$", text, re.M)
    assert re.search(r"^FROM \$\{BASE\}", text, re.M)
    # the project's wheel that build_image.py built on the host from these sources, in its own layer after the
    # dependencies'; without it, built here from the sources (offline from the wheelhouse, or from an index)
    assert "COPY pyproject.toml dist* /tmp/dist/" in text
    assert 'pip install --no-compile --no-index --find-links /tmp/wheelhouse "$own"' in text
    assert "pip install --no-compile --no-index --find-links /tmp/wheelhouse . " in text
    assert text.index("COPY pyproject.toml wheelhouse*") < text.index("COPY common") < text.index("COPY pyproject.toml dist*")
    assert 'ENTRYPOINT ["teleop"]' in text
    for pkg in ("common", "master", "slave", "netem"):
        assert re.search(rf"^COPY {pkg} ", text, re.M), pkg


def _build_image_module():
    spec = importlib.util.spec_from_file_location("build_image", ROOT / "docker" / "build_image.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_offline_base_is_made_by_mmdebstrap_when_installed_else_debootstrap(monkeypatch):
    bi = _build_image_module()
    have = {"mmdebstrap", "debootstrap"}
    monkeypatch.setattr(bi.shutil, "which", lambda name: f"/usr/bin/{name}" if name in have else None)
    assert bi.base_tool() == "mmdebstrap"
    have.discard("mmdebstrap")
    assert bi.base_tool() == "debootstrap"
    have.clear()
    assert bi.base_tool() is None
    cmd = bi.mmdebstrap_cmd("http://mirror.example/debian")
    assert cmd[0] == "mmdebstrap" and cmd[-3:] == ["bookworm", "-", "http://mirror.example/debian"]  # tar on stdout
    assert "--variant=minbase" in cmd and "--include=python3,python3-venv" in cmd  # as the debootstrap base
    assert "--dpkgopt=force-unsafe-io" in cmd


def test_the_base_is_put_together_in_ram_when_a_tmpfs_has_room_and_allows_exec(tmp_path):
    bi = _build_image_module()
    assert bi.scratch_dir((str(tmp_path / "absent"), str(tmp_path))) == str(tmp_path)
    assert bi.scratch_dir((str(tmp_path),), need_bytes=1 << 62) == bi.tempfile.gettempdir()  # no room anywhere


def test_the_offline_base_is_made_from_the_bookworm_mirror_apt_already_uses(tmp_path):
    bi = _build_image_module()
    (tmp_path / "sources.list.d").mkdir()
    (tmp_path / "sources.list").write_text("# deb http://old.example/debian bookworm main\n"
                                           "deb [arch=amd64 signed-by=/k.gpg] http://mirror.example/debian bookworm "
                                           "contrib main\n")
    assert bi.apt_mirror(tmp_path) == "http://mirror.example/debian"
    (tmp_path / "sources.list").write_text("deb http://mirror.example/debian bookworm-updates main\n")
    (tmp_path / "sources.list.d" / "debian.sources").write_text(
        "Types: deb\nURIs: http://security.example/debian-security\nSuites: bookworm-security\nComponents: main\n\n"
        "Types: deb deb-src\n# a comment\nURIs: http://deb822.example/debian\nSuites: bookworm bookworm-updates\n"
        "Components: main\nSigned-By: /usr/share/keyrings/debian-archive-keyring.gpg\n")
    assert bi.apt_mirror(tmp_path) == "http://deb822.example/debian"
    (tmp_path / "sources.list.d" / "debian.sources").write_text("Types: deb\nURIs: http://x/ubuntu\nSuites: jammy\n"
                                                                "Components: main\n")
    assert bi.apt_mirror(tmp_path) is None  # then build_image falls back to deb.debian.org


# ---------------------------------------------------------------------------
# run for real: a Docker engine, the image as `make image` builds it, compose up

# the scenario of `teleop demo`'s own test (tests/nodes/test_nodes.py): its run is the reference here (shared_demo)
RUN_DELAY_S = DEMO_DELAY_S
RUN_DURATION_S = DEMO_DURATION_S
IMAGE = "teleop-vpm:latest"  # what make image tags and the compose files run
# The demo's own tolerance against the deterministic `teleop sim` (FORCE_RMS_TOLERANCE_* in the demo's test,
# tests/nodes/test_nodes.py): a networked run lands within 0.15 N of the simulation's force RMS error (or 50 % of it).
# A container run and a `teleop demo` run are two such samples, so each is within that of the simulation and
# they are within twice it of each other.
FORCE_RMS_TOLERANCE_N = 0.15
FORCE_RMS_TOLERANCE_REL = 0.5

# A run is only a sample of the scenario if its loops ran: with more than this share of 1 ms periods missed in
# either node (the machine lent to other work: on cgroup-v1 hosts every container shares one `docker` group of
# CPU weight 1024 against each host thread), the run is repeated once, and the second must do.
OVERLOADED_MISSED_PCT = 20.0

# The composes: v2 (Go) as a `docker compose` plugin or as the static binary that the test extra's compose-go package
# ships beside its __init__.py, found by import: the package's entry script on PATH (.venv/bin/docker-compose) drops
# the binary's exit status, so it is never run; v1 (Debian's docker-compose 1.29) on PATH, told apart from that entry
# script by its version. Each kind: the first that answers `version --short` with its major version.
COMPOSE_KINDS = {"v2": "compose v2 (a docker compose plugin or the test extra's compose-go)",
                 "v1": "compose v1 (Debian's docker-compose 1.29)"}


def _compose_version(cmd: list[str]) -> str | None:
    try:
        r = subprocess.run([*cmd, "version", "--short"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):  # e.g. compose-go's binary on another architecture
        return None
    v = r.stdout.strip().removeprefix("v")
    return v if r.returncode == 0 and re.fullmatch(r"\d+\.\d+\.\d+\S*", v) else None


def find_composes() -> dict[str, tuple[list[str], str]]:
    """{"v2": (command, version), "v1": (command, version)} for the kinds found here."""
    v2 = [["docker", "compose"]] if shutil.which("docker") else []
    spec = importlib.util.find_spec("compose")  # compose-go; Debian's compose 1.29 package has no binary beside it
    if spec is not None and spec.origin:
        v2.append([str(Path(spec.origin).parent / "docker-compose")])
    v1 = [[str(Path(d) / "docker-compose")] for d in dict.fromkeys(os.environ.get("PATH", "").split(os.pathsep))
          if d and os.access(Path(d) / "docker-compose", os.X_OK)]
    found = {}
    for kind, candidates in (("v2", v2), ("v1", v1)):
        for cmd in candidates:
            v = _compose_version(cmd)
            if v is not None and (v.split(".")[0] == "1") == (kind == "v1"):
                found[kind] = (cmd, v)
                break
    only = os.environ.get("TELEOP_TEST_COMPOSE")  # v1 or v2: both runs on that one
    if only not in (None, "", "v1", "v2"):
        raise ValueError(f"TELEOP_TEST_COMPOSE={only!r}: v1 or v2 (or unset)")
    return {k: c for k, c in found.items() if only in (None, "", k)}


@pytest.fixture(scope="module")
def composes():
    return find_composes()


def _compose_env(out: Path, extra_env: dict | None = None) -> dict:
    """The environment of a compose run: the short scenario, the recording in ``out``."""
    return dict(os.environ, TELEOP_DELAY=f"{RUN_DELAY_S:g}", TELEOP_DURATION=f"{RUN_DURATION_S:g}", TELEOP_FRAMES="0",
                TELEOP_VISION_WAIT="0", TELEOP_OUT=str(out), TELEOP_IMAGE=IMAGE, **(extra_env or {}))


@pytest.mark.parametrize("kind", list(COMPOSE_KINDS))
@pytest.mark.parametrize("name", COMPOSE_FILES)
def test_each_compose_here_accepts_the_file_and_resolves_the_commands_the_cli_tests_check(name, kind, composes,
                                                                                          tmp_path):
    if kind not in composes:
        only = os.environ.get("TELEOP_TEST_COMPOSE")
        pytest.skip(f"{COMPOSE_KINDS[kind]} not found" + (f" (TELEOP_TEST_COMPOSE={only})" if only else ""))
    cmd, _ = composes[kind]
    env = _compose_env(tmp_path / "out", {"TELEOP_CERTS": str(tmp_path / "certs")} if "mtls" in name else None)
    r = subprocess.run([*cmd, "-f", str(ROOT / name), "config", *(["--format", "json"] if kind == "v2" else [])],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-3000:]
    resolved = json.loads(r.stdout) if kind == "v2" else read_block_yaml(r.stdout)  # v1 writes block YAML only
    want = load_compose(name, env)["services"]
    assert {s: svc["command"] for s, svc in resolved["services"].items()} == \
        {s: svc["command"] for s, svc in want.items()}
    assert {svc["image"] for svc in resolved["services"].values()} == {IMAGE}
    # its exit status is its own: a file with a key no compose knows is refused
    bad = tmp_path / "bad.yaml"
    bad.write_text("services:\n  slave:\n    image: x\n    no_such_key: 1\n")
    r = subprocess.run([*cmd, "-f", str(bad), "config", "-q"], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=60)
    assert r.returncode != 0 and "no_such_key" in r.stdout + r.stderr, r.stdout + r.stderr  # refused for that key


def _docker_answers() -> bool:
    return shutil.which("docker") is not None and \
        subprocess.run(["docker", "info"], capture_output=True, timeout=30).returncode == 0


@pytest.fixture(scope="module")
def engine(composes, tmp_path_factory):
    """A running Docker engine and the composes found here; dockerd started here (and stopped) when need be."""
    if not composes:
        pytest.skip("no compose here (the test extra's compose-go, a docker compose plugin or docker-compose)")
    started = None
    if not _docker_answers():
        why = None
        if shutil.which("docker") is None:
            why = "no docker client"
        elif shutil.which("dockerd") is None:
            why = "no dockerd (make test installs docker.io when root)"
        elif os.geteuid() != 0:
            why = "dockerd is not running and starting it needs root"
        if why is None:
            log = open(tmp_path_factory.mktemp("dockerd") / "dockerd.log", "w")
            started = subprocess.Popen(["dockerd"], stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                       start_new_session=True)
            end = time.monotonic() + 60
            while time.monotonic() < end and started.poll() is None and not _docker_answers():
                time.sleep(0.5)
            if not _docker_answers():
                started.terminate()
                started.wait(timeout=30)
                why = f"dockerd did not come up (see {log.name})"
                started = None
        if why is not None:
            pytest.skip(f"no Docker engine can run here: {why}")
    try:
        yield composes
    finally:
        if started is not None:
            started.send_signal(signal.SIGTERM)  # stops its containers and its containerd
            try:
                started.wait(timeout=60)
            except subprocess.TimeoutExpired:
                started.kill()
                started.wait(timeout=10)


@pytest.fixture(scope="module")
def image(engine):
    """The image, built by the code `make image` runs (first time: base + wheelhouse + image, a few minutes)."""
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, str(ROOT / "docker" / "build_image.py"), "--tag", IMAGE], cwd=ROOT,
                       capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, (r.stdout + r.stderr)[-3000:]
    print(f"\nimage built in {time.monotonic() - t0:.1f} s: {r.stdout.strip().splitlines()[-1]}")
    return IMAGE


def _overloaded(m: dict) -> bool:
    return any((m["demo"].get(k) or {}).get("missed_pct", 0) > OVERLOADED_MISSED_PCT
               for k in ("master_loop", "slave_loop"))


def _tolerance(ref: float) -> float:
    return max(FORCE_RMS_TOLERANCE_N, FORCE_RMS_TOLERANCE_REL * ref)


def _sample(run, what: str) -> dict:
    m = run()
    if _overloaded(m):
        print(f"\n{what}: loops missed > {OVERLOADED_MISSED_PCT:g} % of their periods (machine busy): once more")
        m = run()
    return m


@pytest.fixture(scope="module")
def demo_reference(engine, request, tmp_path_factory):
    """`teleop demo` on the scenario the containers run, and `teleop sim` on it: the session's run of the demo's
    own test (tests/conftest.py), repeated here once if its loops were overloaded. Asked for only once the engine
    is there (a session fixture named as an argument would be set up before ``engine`` could skip)."""
    _, _, demo, sim = request.getfixturevalue("shared_demo")
    if _overloaded(demo):
        print(f"\nteleop demo: loops missed > {OVERLOADED_MISSED_PCT:g} % of their periods (machine busy): once more")
        demo = run_demo(tmp_path_factory.mktemp("demo") / "demo", robot_id("demo"))
    return demo, sim


def _compose_for(engine: dict, prefer: str) -> tuple[str, list[str], str]:
    """The compose of kind ``prefer`` when found, else the other: (kind, command, version)."""
    kind = prefer if prefer in engine else next(iter(engine))
    return (kind, *engine[kind])


def _compose_run(compose: tuple[str, list[str], str], compose_file: str, out: Path,
                 extra_env: dict | None = None) -> tuple[dict, str]:
    """compose up (the master ends after RUN_DURATION_S, the others are stopped), then the report."""
    out.mkdir(parents=True, exist_ok=True)
    env = _compose_env(out, extra_env)
    kind, cmd, version = compose
    project = f"teleoptest{os.getpid()}{out.name.replace('-', '').replace('_', '').lower()}"
    base = [*cmd, "-p", project, "-f", str(ROOT / compose_file)]
    t0 = time.monotonic()
    try:
        up = subprocess.run([*base, "up", "--no-build", "--abort-on-container-exit", "--exit-code-from", "master"],
                            cwd=ROOT, env=env, capture_output=True, text=True,
                            timeout=RUN_DURATION_S + 2 * RUN_DELAY_S + 150)
    finally:
        subprocess.run([*base, "down", "--volumes", "--remove-orphans"], cwd=ROOT, env=env, capture_output=True,
                       timeout=120)
    log = up.stdout + up.stderr
    assert up.returncode == 0, log[-4000:]
    print(f"\n{compose_file}: compose {kind} ({version}) up {time.monotonic() - t0:.1f} s")
    r = subprocess.run([sys.executable, "-m", "common.app.cli", "demo", "--report-only", "--out", str(out), "--no-plots"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    return json.loads((out / "metrics.json").read_text()), log


def _check_against_demo(m: dict, demo_reference) -> None:
    demo, sim = demo_reference
    # the containers ran the scenario: contact reached and evaluated, the delay netem's, the model identified
    assert m["first_contact_t_cmd_s"] is not None and m["evaluated_s"] > 5.0
    # the round trip beyond netem's two delays is the loops' phases and the state period (10 ms): a few ms on a quiet
    # machine, and a busy one stretches it in the containers and on the host alike (make test-loaded 12-25: 11.4 ms
    # in both compose runs), so it is held to 10 ms or twice the host demo's of this session, + 5 ms
    over, over_demo = m["demo"]["rtt_s_median"] - 2 * RUN_DELAY_S, demo["demo"]["rtt_s_median"] - 2 * RUN_DELAY_S
    assert 0.0 <= over < max(0.010, 2 * over_demo + 0.005), (over, over_demo)
    assert abs(m["params"]["stiffness"] - m["truth"]["stiffness"]) < 0.05 * m["truth"]["stiffness"]
    assert m["demo"]["commands_received"] > 0.9 * m["demo"]["commands_sent"]
    fe, fd, fs = m["force_rms_error_N"], demo["force_rms_error_N"], sim["force_rms_error_N"]
    print(f"force RMS error: containers {fe:.3f} N, teleop demo {fd:.3f} N, teleop sim {fs:.3f} N; round trip beyond "
          f"the delays: containers {over * 1e3:.1f} ms, teleop demo {over_demo * 1e3:.1f} ms")
    assert abs(fe - fd) <= 2 * _tolerance(fs), (fe, fd, fs)


@pytest.mark.slow
@pytest.mark.network
def test_compose_runs_slave_netem_and_master_in_three_containers_and_the_report_agrees_with_teleop_demo(
        engine, image, demo_reference, tmp_path):
    compose = _compose_for(engine, "v2")
    m = _sample(lambda: _compose_run(compose, "compose.yaml", tmp_path / f"plain{time.monotonic_ns()}")[0],
                "compose.yaml")
    _check_against_demo(m, demo_reference)


@pytest.mark.slow
@pytest.mark.network
def test_compose_over_mutual_tls_with_access_control_agrees_with_teleop_demo(engine, image, demo_reference, tmp_path):
    certs = tmp_path / "certs"
    r = subprocess.run([sys.executable, "-m", "common.app.cli", "certs", str(certs), "--robot", "r1", "--slave-host",
                        "slave", "--hosts", "netem", "--certs-path", "/certs"], cwd=ROOT, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    logs = []
    compose = _compose_for(engine, "v1")

    def run():
        m, log = _compose_run(compose, "compose.mtls.yaml", tmp_path / f"mtls{time.monotonic_ns()}",
                              {"TELEOP_CERTS": str(certs)})
        logs.append(log)
        return m

    m = _sample(run, "compose.mtls.yaml")
    # every link was TLS (the files allow no other protocol): the nodes' start lines give their endpoints
    log = logs[-1]
    assert "listen=['tls/0.0.0.0:7447']" in log and "connect=['tls/slave:7447']" in log
    assert "connect=['tls/netem:7448']" in log and "tcp/" not in log
    _check_against_demo(m, demo_reference)
