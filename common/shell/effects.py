"""User effect files: Python files that register terms with ``common.terms.register``.

An effects file is *code*: loading it runs it, with the rights of the process that loads it. Give only
files you trust (``--effects-file`` says so in its help). Every command that builds a model accepts it
(``teleop sim``, ``slave``, ``master``, ``diagnose``), and the master's live-diagnosis child process loads the
same files, so an effect the diagnosis recommends is one the running system can add.
"""

from __future__ import annotations

import runpy
from pathlib import Path

HELP = ("Python file registering user terms with common.terms.register (repeatable); it is run as code with "
        "this process's rights: give only files you trust")


class EffectsFileError(ValueError):
    """An effects file is missing or failed while it ran; the message is one line naming it."""


def load_effects_files(files) -> None:
    """Run each file once (its ``register`` calls add terms to this process's registry)."""
    for f in files or ():
        path = Path(f)
        if not path.is_file():
            raise EffectsFileError(f"{f}: effects file not found")
        try:
            runpy.run_path(str(path), run_name="teleop_effects")
        except Exception as e:
            raise EffectsFileError(f"{f}: effects file failed: {type(e).__name__}: {e}".splitlines()[0]) from None
