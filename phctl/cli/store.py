"""phctl store ls | show | verify | gc | name | unname | export | import."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .console import emit, note, stdout_console
from .options import StoreOption

app = typer.Typer(
    help="Inspect and maintain the model store.", no_args_is_help=True, add_completion=False, rich_markup_mode=None
)


@app.command("ls", short_help="List objects, their names and what they hold.")
def ls(
    store: StoreOption = None,
    json_output: Annotated[bool, typer.Option("--json", help="JSON lines instead of a table.")] = False,
) -> None:
    """List objects: hash, kind, names, dimensions, and a submodel's seed and recorded test error."""
    import json

    from ..workflows import store as verbs

    listing = verbs.list_objects(store)
    rows, root = listing.rows, listing.root
    if json_output:
        for r in rows:
            emit(json.dumps(r))
        return
    if not rows:
        note(f"store {root} is empty")
        return
    from rich.table import Table

    t = Table(title=f"store {root}")
    for c in ("hash", "kind", "names", "n", "detail"):
        t.add_column(c)
    for r in rows:
        t.add_row(r["hash"][:12], r["kind"], ", ".join(r["names"]), str(r.get("state_dim", "")), _detail(r))
    stdout_console().print(t)


def _detail(row: dict) -> str:
    if row["kind"] == "composite":
        return f"{row['submodels']} submodels" + (f": {', '.join(row['parts'])}" if row.get("parts") else "")
    if row["kind"] == "ensemble":
        line = f"{row['members']} {row['member_kind']} members"
        if row.get("calibrated") and row.get("coverage_before") is not None:
            line += f", calibrated (90% band coverage {row['coverage_before']:.2f} -> {row['coverage_after']:.2f})"
        elif row.get("calibrated"):
            line += ", calibrated by its parts"
        return line
    if row["kind"] == "known":
        params = ",".join(f"{k}={v}" for k, v in row["system"].get("params", {}).items())
        return f"{row['system'].get('kind')}:{params}"
    if row["kind"] != "phnn":
        return ""
    kept = f" (best of {row['restarts']} restarts)" if row.get("restarts") else ""  # train --restarts N
    parts = [] if row.get("seed") is None else [f"seed {row['seed']}{kept}"]
    if row.get("test_one_step_error") is not None:
        parts.append(f"test one-step error {row['test_one_step_error']:.3g}")
    if row.get("test_simulation_rms") is not None:  # one per measured coordinate
        rms = row["test_simulation_rms"]
        parts.append("test simulation RMS " + " ".join(f"{v:.3g}" for v in (rms if isinstance(rms, list) else [rms])))
    if row.get("free_directions"):
        parts.append(f"energy not identifiable ({row['free_directions']} free)")
    return ", ".join(parts)


@app.command("show", short_help="Print an object's header as JSON.")
def show(ref: Annotated[str, typer.Argument(help="Name, hash or hash prefix.")], store: StoreOption = None) -> None:
    """Print an object's header (architecture, provenance, coupling) as JSON."""
    import json

    from ..workflows import store as verbs

    shown = verbs.show(ref, store)
    emit(json.dumps({"hash": shown.hash, **shown.header}, indent=2, sort_keys=True))
    if shown.energy:
        note(shown.energy)


@app.command("verify", short_help="Re-hash every object; exit 5 on damage.")
def verify(store: StoreOption = None) -> None:
    """Re-hash every object and check every name; exit 5 on any damage."""
    from ..errors import StoreDamagedError
    from ..workflows import store as verbs

    checked = verbs.verify(store)
    for p in checked.problems:
        emit(p)
    if checked.problems:
        raise StoreDamagedError(
            f"{len(checked.problems)} problem(s) in {checked.objects} object(s) of store {checked.root}"
        )
    note(f"{checked.objects} object(s) and {checked.names} name(s) verified in {checked.root}")


@app.command("gc", short_help="Delete objects no name reaches.")
def gc(
    store: StoreOption = None,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Only list what would be deleted.")] = False,
) -> None:
    """Delete objects that no name reaches, directly or through composites and ensembles.

    A symbolic link in the store is damage: gc never follows it nor deletes it, deletes the
    rest, and exits 5 naming it.
    """
    from ..errors import StoreDamagedError
    from ..workflows import store as verbs

    done = verbs.gc(store, dry_run=dry_run)
    for d in done.deleted:
        emit(d)
    note(f"{'would delete' if dry_run else 'deleted'} {len(done.deleted)} unreachable object(s)")
    if done.links:
        raise StoreDamagedError(
            f"left {len(done.links)} symbolic link(s) untouched, never followed: {done.links[0]}"
            f"{' and others' if len(done.links) > 1 else ''}; remove them by hand ('phctl store verify' lists them)"
        )


@app.command("name", short_help="Name an object (or move a name to it).")
def name(
    ref: Annotated[str, typer.Argument(help="Name, hash or hash prefix of the object.")],
    new_name: Annotated[str, typer.Argument(metavar="NAME", help="The name to give it (an existing name moves).")],
    store: StoreOption = None,
) -> None:
    """Give an object a name (or move an existing name to it); prints the object's hash."""
    from ..workflows import store as verbs

    digest, before = verbs.name(ref, new_name, store)
    if before and before != digest:
        note(f"moved name {new_name} from {before[:12]} to {digest[:12]}")
    emit(digest)


@app.command("unname", short_help="Delete names.")
def unname(
    names: Annotated[list[str], typer.Argument(metavar="NAME...", help="Names to delete.")],
    store: StoreOption = None,
) -> None:
    """Delete names; their objects stay until 'phctl store gc' finds nothing else reaches them."""
    from ..workflows import store as verbs

    count = verbs.unname(names, store)
    note(f"deleted {count} name(s); 'phctl store gc' deletes objects nothing reaches any more")


@app.command("export", short_help="Write objects and names into a bundle.")
def export(
    refs: Annotated[list[str], typer.Argument(metavar="REF...", help="Names, hashes or hash prefixes.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The bundle file to write (a tar archive).")],
    store: StoreOption = None,
) -> None:
    """Write objects, what they use (a composite's submodels, an ensemble's members) and the names given into one bundle file."""
    from ..workflows import store as verbs

    digests, names = verbs.export(refs, out, store)
    note(f"wrote {out}: {len(set(digests))} object(s) asked for, with what they use, and {len(names)} name(s)")
    for d in dict.fromkeys(digests):
        emit(d)


@app.command("import", short_help="Add a bundle's objects and names.")
def import_(
    bundle: Annotated[Path, typer.Argument(help="A bundle written by 'phctl store export'.")],
    store: StoreOption = None,
    force: Annotated[bool, typer.Option("--force", help="Move names that already name other objects here.")] = False,
) -> None:
    """Add a bundle's objects and names to the store, after checking every object against its hash."""
    from ..workflows import store as verbs

    done = verbs.import_(bundle, store, force=force)
    note(f"imported {len(done.objects)} object(s) ({done.new} new) and {len(done.names)} name(s) into {done.root}")
    for n, d in done.names.items():
        note(f"  {n} -> {d[:12]}")
    for d in done.objects:
        emit(d)
