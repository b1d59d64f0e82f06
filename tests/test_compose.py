"""compose.yaml and the Dockerfile, tested without a Docker engine.

compose.yaml parses (with PyYAML when it is installed, else with the small
block-YAML reader below, which understands exactly the subset the file uses
and fails loudly on anything else), its three services run the image's
``teleop`` entry point with flags the CLI accepts, and their endpoints chain
slave <- netem <- master, so the master reaches the slave only through netem.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from common.app.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]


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


def load_compose() -> dict:
    text = (ROOT / "compose.yaml").read_text()
    mine = read_block_yaml(text)
    try:
        import yaml
    except ImportError:
        return mine
    theirs = yaml.safe_load(text)
    assert theirs == mine  # the small reader and PyYAML agree on this file
    return theirs


def test_compose_file_parses_into_slave_netem_and_master_services():
    doc = load_compose()
    assert set(doc["services"]) == {"slave", "netem", "master"}
    for name, svc in doc["services"].items():
        assert isinstance(svc["command"], list) and svc["command"][0] == name
        assert svc["image"] == "teleop-vpm:latest"
        assert svc.get("stop_signal") == "SIGINT"  # the nodes stop cleanly on it
    assert doc["services"]["slave"]["build"] == "."
    assert doc["services"]["netem"]["depends_on"] == ["slave"]
    assert doc["services"]["master"]["depends_on"] == ["netem"]


@pytest.mark.parametrize("service", ["slave", "netem", "master"])
def test_each_compose_service_runs_a_teleop_command_the_cli_accepts(service):
    argv = load_compose()["services"][service]["command"]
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


def test_dockerfile_installs_the_package_and_runs_teleop():
    text = (ROOT / "Dockerfile").read_text()
    assert re.search(r"^FROM python:3\.1[1-9]", text, re.M)
    assert re.search(r"^RUN pip install \.", text, re.M)
    assert 'ENTRYPOINT ["teleop"]' in text
    for pkg in ("common", "master", "slave", "netem"):
        assert re.search(rf"^COPY {pkg} ", text, re.M), pkg
