"""The documentation cannot drift from the program: every command and option is documented,
the README's front door is what the brief promises, and its library example runs."""

import re
from pathlib import Path

import pytest
import typer

from phctl.cli.app import app

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()
CLI_DOC = (ROOT / "docs" / "cli.md").read_text()


def _commands():
    """(path, click command) for every leaf command, store verbs included."""
    out = []

    def walk(group, prefix):
        for name, sub in group.commands.items():
            if hasattr(sub, "commands"):
                walk(sub, [*prefix, name])
            else:
                out.append((" ".join([*prefix, name]), sub))

    walk(typer.main.get_command(app), ["phctl"])
    return out


COMMANDS = _commands()


def _section(path: str) -> str:
    """The text of the section headed `path` in docs/cli.md, up to the next heading of its level or above."""
    m = re.search(rf"^(#+) `{re.escape(path)}`\s*$", CLI_DOC, re.MULTILINE)
    assert m, f"docs/cli.md has no section headed `{path}`"
    level = len(m.group(1))
    rest = CLI_DOC[m.end() :]
    end = re.search(rf"^#{{1,{level}}} ", rest, re.MULTILINE)
    return rest[: end.start()] if end else rest


def test_the_command_list_is_complete():
    names = {p for p, _ in COMMANDS}
    assert {"phctl train", "phctl store import", "phctl store unname", "phctl store export"} <= names
    assert len(names) == 21


@pytest.mark.parametrize(("path", "command"), COMMANDS, ids=[p for p, _ in COMMANDS])
def test_every_command_and_option_is_documented(path, command):
    section = _section(path)
    for param in command.params:
        for opt in getattr(param, "opts", []):
            if opt.startswith("--"):
                shared = path.startswith("phctl store") and opt == "--store"  # said once for all verbs
                assert shared or opt in section, f"{path}: {opt} is not in its section of docs/cli.md"
    verb = path.split()[-1]
    listed = f"`{path}`" in README or (path.startswith("phctl store") and f"`{verb}`" in README)
    assert listed, f"{path} is missing from the README's command table"


def test_the_readme_is_a_front_door():
    assert len(README.splitlines()) <= 200
    quick = README.split("## Quick start", 1)[1]
    found = re.search(r"```sh\n(.*?)```", quick, re.DOTALL)
    assert found, "the Quick start has no sh block"
    block = found.group(1)
    commands = [line for line in block.splitlines() if line.strip()]
    assert commands == ["pip install . && phctl demo", "pip install '.[test]' && python -m pytest"]


def test_relative_links_resolve():
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", doc.read_text()):
            if "://" in target:
                continue
            assert (doc.parent / target).exists(), f"{doc.name} links to missing {target}"


@pytest.mark.slow
def test_the_readme_library_example_runs(tmp_path, monkeypatch):
    code = README.split("## As a library", 1)[1]
    found = re.search(r"```python\n(.*?)```", code, re.DOTALL)
    assert found, "the library section has no python block"
    example = found.group(1)
    example = example.replace("steps=2000", "steps=50")  # the same calls, quicker
    monkeypatch.chdir(tmp_path)
    printed = []
    exec(compile(example, "README.md", "exec"), {"print": lambda *a: printed.append(a)})
    (digest, free), (ratio,) = printed
    assert len(digest) == 64
    assert free == 0
    assert 0 < ratio < 1  # better than predicting x[t+1] = x[t], even after 50 steps


def test_the_example_system_files_are_valid():
    from phctl.io.systemfile import read_parts_file

    files = sorted((ROOT / "examples" / "parts").glob("*.toml"))
    assert [f.stem for f in files] == ["chain", "motor_arm", "rlc_pair"]
    for f in files:
        description = read_parts_file(f)
        assert all(e.known or e.model for e in description.entries)
        assert not description.wiring.unknown
