"""The privacy rule (CONTRIBUTING.md): .ci/check_private.py passes on phctl/ and fails, naming the
file and the import, on each kind of cross-package private import planted in a copy of a package."""

import subprocess
import sys
from pathlib import Path

import pytest
from helpers import ROOT

CHECK = ROOT / ".ci" / "check_private.py"


def check(*dirs: Path | str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(CHECK), *map(str, dirs)], cwd=cwd, capture_output=True, text=True)


def test_phctl_imports_no_private_name_across_packages():
    done = check()
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout == ""


def plant(tmp_path: Path, files: dict[str, str]) -> Path:
    for name, text in {"phctl/__init__.py": "", "phctl/a/__init__.py": "", "phctl/b/__init__.py": "", **files}.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    return tmp_path


@pytest.mark.parametrize(
    ("line", "offender"),
    [
        ("from ..a._impl import thing", "phctl.a._impl"),  # another package's private module
        ("from phctl.a._impl import thing", "phctl.a._impl"),
        ("import phctl.a._impl", "phctl.a._impl"),
        ("from ..a import _helper", "phctl.a._helper"),  # another package's private name
        ("from .mod import _helper", "phctl.b.mod._helper"),  # a sibling module's private name
        ("from .._version import v", "phctl._version"),  # a private module of phctl but _runtime
    ],
)
def test_each_kind_of_cross_package_import_is_named(tmp_path, line, offender):
    root = plant(tmp_path, {"phctl/b/user.py": line + "\n"})
    done = check("phctl", cwd=root)
    assert done.returncode == 1
    assert done.stdout.splitlines() == [f"phctl/b/user.py: {offender}"]


def test_own_package_and_the_internal_namespace_are_allowed(tmp_path):
    lines = [
        "from ._impl import thing",  # its own package's private module
        "from phctl.b._impl import thing",
        "from . import _impl",
        "from .._runtime.host import to_device",  # the named internal namespace, from anywhere in phctl
        "from phctl._runtime import precision",
        "from ..a import public",
    ]
    root = plant(tmp_path, {"phctl/b/user.py": "\n".join(lines) + "\n"})
    done = check("phctl", cwd=root)
    assert done.returncode == 0, done.stdout


def test_outside_phctl_only_the_internal_namespace_and_public_names(tmp_path):
    text = "from phctl._runtime.host import to_device\nfrom phctl.a import b\nfrom phctl.a._impl import c\n"
    root = plant(tmp_path, {"tests/test_x.py": text})
    done = check("tests", cwd=root)
    assert done.returncode == 1
    assert done.stdout.splitlines() == ["tests/test_x.py: phctl.a._impl"]
