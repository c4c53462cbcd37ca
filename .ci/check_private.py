"""Fail on a private name or private module imported across packages (CONTRIBUTING.md, "Privacy").

    python .ci/check_private.py [DIR ...]     (default: phctl)

For each ``from X import Y`` (and ``import X``) of phctl in a file under DIR, X resolved to its
absolute dotted path, it flags:

- a private module segment (a leading ``_``, not a dunder) whose parent package is not the
  importer's own package: ``phctl/cli/train.py`` may not import ``phctl.models._config``,
  ``phctl/models/_phnn.py`` may import ``phctl.models._config``;
- a private name Y imported from any module but the importer's own package (so not from a
  sibling module either: a name one module shares is a public name of a private module).

One namespace is internal rather than private: ``phctl._runtime`` (devices, precision, numbers,
host constants, digests) is what phctl's packages share, its internal API. Every module in phctl
may import its modules and their public names, and so may tests and benchmarks, which otherwise
use the public API: outside phctl any other private module or name is flagged.

Exit 1 listing each offender as ``file: module.name``; exit 0 if there is none.
"""

from __future__ import annotations

import ast
import pathlib
import sys

PACKAGE = "phctl"
INTERNAL = (PACKAGE, "_runtime")  # the named internal namespace: importable from anywhere


def _private(segment: str) -> bool:
    return segment.startswith("_") and not segment.startswith("__")


def _package_of(path: pathlib.Path) -> tuple[str, ...]:
    """The dotted package a file's module lives in (``phctl/cli/train.py`` -> phctl.cli)."""
    parts = path.with_suffix("").parts
    return parts[:-1]


def _imports(tree: ast.AST, here: tuple[str, ...]):
    """(module path, imported names) of each import of phctl in ``tree``, made absolute."""
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield tuple(alias.name.split(".")), ()
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                if here[:1] != (PACKAGE,):
                    continue  # a relative import outside phctl: not phctl's
                base = here[: len(here) - node.level + 1] + tuple((node.module or "").split(".") if node.module else ())
            else:
                base = tuple((node.module or "").split("."))
            yield base, tuple(a.name for a in node.names)


def offenders(path: pathlib.Path) -> list[str]:
    """Each cross-package private import of one file, as ``module.name``."""
    here = _package_of(path)
    bad = []
    for base, names in _imports(ast.parse(path.read_text(), str(path)), here):
        if base[:1] != (PACKAGE,):
            continue
        for i, segment in enumerate(base):
            if _private(segment):
                if base[: i + 1] != INTERNAL and here != base[:i]:
                    bad.append(".".join(base))
                break
        for name in names:
            if _private(name) and here != base:
                bad.append(".".join((*base, name)))
    return sorted(set(bad))


def main(argv: list[str]) -> int:
    roots = [pathlib.Path(a) for a in argv] or [pathlib.Path(PACKAGE)]
    found = [
        f"{f}: {o}"
        for root in roots
        for f in sorted(root.rglob("*.py*"))
        if f.suffix in (".py", ".pyi")
        for o in offenders(f)
    ]
    for line in found:
        print(line)
    if found:
        print(
            f"{len(found)} private name(s) or module(s) imported across packages: make each a public name of "
            "its package (re-exported once), or move what packages share into phctl._runtime "
            "(CONTRIBUTING.md, 'Privacy')",
            file=sys.stderr,
        )
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
