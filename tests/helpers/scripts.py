"""The Python scripts under tests/scripts/, each run in a fresh process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Mapping
from typing import Any

from . import TESTS

SCRIPTS = TESTS / "scripts"


def run_script(name: str, *args: object, env: Mapping[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """``python tests/scripts/<name> args...`` with its output captured, and tests/ on its path so
    that it imports helpers as the tests do. ``env`` replaces this process's environment."""
    env = dict(os.environ if env is None else env)
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS), *([env["PYTHONPATH"]] if env.get("PYTHONPATH") else [])])
    return subprocess.run(
        [sys.executable, str(SCRIPTS / name), *map(str, args)], capture_output=True, text=True, env=env
    )


def cold(env: Mapping[str, str] | None = None) -> dict[str, str]:
    """``env`` (default this process's environment) without any persistent compilation cache:
    neither phctl's nor the run's own that tests/conftest.py sets, so that a fresh process
    compiles every program it runs, as a user's first command does."""
    env = dict(os.environ if env is None else env)
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    return {**env, "PHCTL_COMPILATION_CACHE": "off"}


def last_json(p: subprocess.CompletedProcess[str]) -> Any:
    """The JSON a script printed on its last line of stdout."""
    lines = p.stdout.strip().splitlines()
    assert lines, f"{p.args[1]} printed nothing (exit code {p.returncode}): {p.stderr[-2000:]}"
    return json.loads(lines[-1])
