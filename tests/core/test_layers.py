"""The code's own shape: the import floors of ARCHITECTURE.md, read from every module with ``ast``.

floor 4  common/app/                 the composition root: may import everything; imported only by the entry
                                     point, tests and bench
floor 3  master/ slave/ netem/       import floors 1-2 only, never each other, never common/app/
floor 2  common/shell/               imports floor 1 only: never a side, never common/app/
floor 1  common/ (the rest)          the pure core: never common/shell/, common/app/ or a side; no clock,
                                     socket, thread, argparse or Zenoh

Outside common/app/, a project import inside a function (the usual way to dodge an import cycle) is refused,
and argparse is used nowhere but common/app/. Each failure names file and line.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("common", "master", "slave", "netem")
SIDES = ("master", "slave", "netem")
CORE_FORBIDDEN = ("time", "threading", "socket", "zenoh", "argparse", "multiprocessing", "subprocess", "asyncio")


def _module_of(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def floor_of(module: str) -> tuple[int, str]:
    """(floor, unit): unit is the side for floor 3, else the floor's package."""
    parts = module.split(".")
    if parts[0] == "common":
        if len(parts) > 1 and parts[1] == "app":
            return 4, "common.app"
        if len(parts) > 1 and parts[1] == "shell":
            return 2, "common.shell"
        return 1, "common"
    return 3, parts[0]


def _imports(tree: ast.AST, module: str, is_pkg: bool):
    """(line, imported module, inside a function?, a name from a from-import?) for every import in ``tree``."""
    package = module if is_pkg else module.rpartition(".")[0]

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.Import):
                for a in child.names:
                    yield child.lineno, a.name, in_function, False
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")
                    base = base[:len(base) - (child.level - 1)]
                    target = ".".join(base + ([child.module] if child.module else []))
                else:
                    target = child.module or ""
                yield child.lineno, target, in_function, False
                for a in child.names:  # "from common import wire" imports the module common.wire
                    yield child.lineno, f"{target}.{a.name}", in_function, True
            yield from visit(child, inner)

    yield from visit(tree, False)


def violations(root: Path = ROOT) -> list[str]:
    """Every import that breaks the floors, as 'file:line: what'."""
    out = []
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            module = _module_of(path) if root == ROOT else ".".join(path.relative_to(root).with_suffix("").parts)
            if module.endswith(".__init__"):
                module = module[: -len(".__init__")]
            floor, unit = floor_of(module)
            rel = path.relative_to(root)
            for line, target, in_function, is_name in _imports(ast.parse(path.read_text(), str(path)), module,
                                                      path.name == "__init__.py"):
                top = target.split(".")[0]
                where = f"{rel}:{line}"
                if top == "argparse" and floor != 4:
                    out.append(f"{where}: argparse outside common/app/ (flags belong to the composition root)")
                if floor == 1 and top in CORE_FORBIDDEN:
                    out.append(f"{where}: the core (floor 1) imports {target!r}: no clock, socket, thread or I/O")
                if top not in PACKAGES:
                    continue
                t_floor, t_unit = floor_of(target)
                if in_function and floor != 4 and not is_name:
                    out.append(f"{where}: project import of {target!r} inside a function (an import cycle dodged?)")
                if t_unit == unit:
                    continue
                if floor == 4:
                    continue
                if t_floor == 4:
                    out.append(f"{where}: {unit} imports the composition root {target!r}")
                elif t_floor == 3 and floor == 3:
                    out.append(f"{where}: side {unit} imports another side, {target!r}")
                elif t_floor > floor:
                    out.append(f"{where}: floor {floor} ({unit}) imports floor {t_floor} ({target!r})")
    return list(dict.fromkeys(out))  # "from a import b" checks a and a.b: one line per finding


def test_every_import_keeps_to_its_floor():
    bad = violations()
    assert not bad, "imports that break the floors (ARCHITECTURE.md):\n" + "\n".join(bad)


@pytest.mark.parametrize("where, text, expect", [
    ("master/x.py", "from slave.hal import Hardware\n", "side master imports another side"),
    ("slave/x.py", "import netem.shaper\n", "side slave imports another side"),
    ("common/x.py", "from master.core import MasterController\n", "floor 1 (common) imports floor 3"),
    ("common/shell/x.py", "from slave import servo\n", "floor 2 (common.shell) imports floor 3"),
    ("common/x.py", "from common.shell import runtime\n", "floor 1 (common) imports floor 2"),
    ("master/x.py", "from common.app import build\n", "imports the composition root"),
    ("slave/x.py", "def f():\n    from common import wire\n", "inside a function"),
    ("common/x.py", "import time\n", "no clock"),
    ("netem/x.py", "import argparse\n", "argparse outside common/app/"),
])
def test_the_layer_check_fails_on_each_kind_of_wrong_import(tmp_path, where, text, expect):
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
    (tmp_path / "common" / "shell").mkdir()
    f = tmp_path / where
    f.write_text(text)
    bad = violations(tmp_path)
    assert any(expect in b and where in b for b in bad), bad


def test_the_composition_root_may_import_every_side(tmp_path):
    for pkg in PACKAGES:
        (tmp_path / pkg).mkdir()
    (tmp_path / "common" / "app").mkdir()
    (tmp_path / "common" / "app" / "x.py").write_text(
        "import argparse\nfrom master import node\nfrom slave import node\n\ndef f():\n    from netem import node\n")
    assert violations(tmp_path) == []
