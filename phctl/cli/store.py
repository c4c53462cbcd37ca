"""phctl store ls | show | verify | gc."""

from __future__ import annotations

from typing import Annotated

import typer

from .common import StoreOption, emit, note, open_store

app = typer.Typer(help="Inspect and maintain the model store.", no_args_is_help=True, add_completion=False)


@app.command("ls")
def ls(
    store: StoreOption = None,
    json_output: Annotated[bool, typer.Option("--json", help="JSON lines instead of a table.")] = False,
) -> None:
    """List objects: hash, kind, names, dimensions, and a submodel's seed and recorded test error."""
    import json

    from ..errors import StoreDamagedError
    from ..io.models import read_header

    st = open_store(store)
    names: dict[str, list[str]] = {}
    for n, d in st.refs().items():
        names.setdefault(d, []).append(n)
    rows = []
    for d in st.list_objects():
        try:
            h = read_header(st, d)
        except StoreDamagedError:
            rows.append({"hash": d, "kind": "DAMAGED", "names": names.get(d, [])})
            continue
        row = {"hash": d, "kind": h["kind"], "names": names.get(d, [])}
        if h["kind"] == "phnn":
            row["state_dim"], row["control_dim"] = h["config"]["state_dim"], h["config"]["control_dim"]
            row["test_one_step_error"] = h["provenance"].get("losses", {}).get("test_one_step_error")
            row["seed"] = h["provenance"].get("training", {}).get("seed")
        else:
            row["state_dim"] = h["coupling"]["shape"][0]
            row["submodels"] = len(h["submodels"])
        rows.append(row)
    if json_output:
        for r in rows:
            emit(json.dumps(r))
        return
    if not rows:
        note(f"store {st.root} is empty")
        return
    from rich.table import Table

    from .common import stdout_console

    t = Table(title=f"store {st.root}")
    for c in ("hash", "kind", "names", "n", "detail"):
        t.add_column(c)
    for r in rows:
        detail = ""
        if r["kind"] == "phnn":
            parts = [] if r.get("seed") is None else [f"seed {r['seed']}"]
            if r.get("test_one_step_error") is not None:
                parts.append(f"test one-step error {r['test_one_step_error']:.3g}")
            detail = ", ".join(parts)
        elif r["kind"] == "composite":
            detail = f"{r['submodels']} submodels"
        t.add_row(r["hash"][:12], r["kind"], ", ".join(r["names"]), str(r.get("state_dim", "")), detail)
    stdout_console().print(t)


@app.command("show")
def show(ref: Annotated[str, typer.Argument(help="Name, hash or hash prefix.")], store: StoreOption = None) -> None:
    """Print an object's header (architecture, provenance, coupling) as JSON."""
    import json

    from ..io.models import read_header

    st = open_store(store)
    d = st.resolve(ref)
    emit(json.dumps({"hash": d, **read_header(st, d)}, indent=2, sort_keys=True))


@app.command("verify")
def verify(store: StoreOption = None) -> None:
    """Re-hash every object and check every name; exit 5 on any damage."""
    from ..errors import StoreDamagedError

    st = open_store(store)
    problems = st.verify()
    for p in problems:
        emit(p)
    count = len(st.list_objects())
    if problems:
        raise StoreDamagedError(f"{len(problems)} problem(s) in {count} object(s) of store {st.root}")
    note(f"{count} object(s) and {len(st.refs())} name(s) verified in {st.root}")


@app.command("gc")
def gc(
    store: StoreOption = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Only list what would be deleted.")] = False,
) -> None:
    """Delete objects that no name reaches, directly or through composites."""
    from ..io.models import gc as collect

    st = open_store(store)
    doomed = collect(st, dry_run=dry_run)
    for d in doomed:
        emit(d)
    note(f"{'would delete' if dry_run else 'deleted'} {len(doomed)} unreachable object(s)")
