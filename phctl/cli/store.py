"""phctl store ls | show | verify | gc | name | unname | export | import."""

from __future__ import annotations

from pathlib import Path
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
            row["free_directions"] = h["provenance"].get("identifiability", {}).get("free_directions")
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
            if r.get("free_directions"):
                parts.append(f"energy not identifiable ({r['free_directions']} free)")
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
    header = read_header(st, d)
    emit(json.dumps({"hash": d, **header}, indent=2, sort_keys=True))
    if header.get("kind") == "phnn":
        note(describe_energy_model(header))


def describe_energy_model(header: dict) -> str:
    """One line on stderr: where R acts, the form of H, and the recorded identifiability check."""
    from ..io.models import LEGACY_CONFIG

    c = {**LEGACY_CONFIG, **header["config"]}
    line = (
        f"R: {c['dissipation']} on {c['dissipation_on']}{' (diagonal)' if c['dissipation_diagonal'] else ''}; "
        f"H: {c['hamiltonian']}; G on {c['input_on']}"
    )
    ident = header.get("provenance", {}).get("identifiability")
    if ident is None:
        return line + "; identifiability not checked (trained before phctl checked it)"
    if ident["free_directions"] == 0:
        return line + "; energy identifiable to first order"
    return line + (
        f"; energy NOT identifiable: {ident['free_directions']} free direction(s) at first order "
        "(retrain with --dissipation-on momenta, --dissipation-diagonal or --hamiltonian separable)"
    )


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


@app.command("name")
def name(
    ref: Annotated[str, typer.Argument(help="Name, hash or hash prefix of the object.")],
    new_name: Annotated[str, typer.Argument(metavar="NAME", help="The name to give it (an existing name moves).")],
    store: StoreOption = None,
) -> None:
    """Give an object a name (or move an existing name to it); prints the object's hash."""
    from ..io.store import check_name

    check_name(new_name)
    st = open_store(store)
    st.resolve(ref)  # an unknown ref fails here, before the lock would create a missing store
    with st.lock():
        digest = st.resolve(ref)
        before = st.refs().get(new_name)
        st.set_ref(new_name, digest)
    if before and before != digest:
        note(f"moved name {new_name} from {before[:12]} to {digest[:12]}")
    emit(digest)


@app.command("unname")
def unname(
    names: Annotated[list[str], typer.Argument(metavar="NAME...", help="Names to delete.")],
    store: StoreOption = None,
) -> None:
    """Delete names; their objects stay until 'phctl store gc' finds nothing else reaches them."""
    from ..errors import ReferenceNotFoundError

    st = open_store(store)

    def check_all_exist():  # all or nothing
        unknown = [n for n in names if n not in st.refs()]
        if unknown:
            raise ReferenceNotFoundError(f"no name {unknown[0]!r} in store {st.root}; see 'phctl store ls'")

    check_all_exist()  # before the lock would create a missing store
    with st.lock():
        check_all_exist()
        for n in dict.fromkeys(names):
            st.remove_ref(n)
    note(f"deleted {len(set(names))} name(s); 'phctl store gc' deletes objects nothing reaches any more")


@app.command("export")
def export(
    refs: Annotated[list[str], typer.Argument(metavar="REF...", help="Names, hashes or hash prefixes.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="The bundle file to write (a tar archive).")],
    store: StoreOption = None,
) -> None:
    """Write objects, what they use (a composite's submodels) and the names given into one bundle file."""
    from ..io.atomic import write_bytes_atomic
    from ..io.bundle import bundle_bytes

    st = open_store(store)
    for r in refs:  # an unknown ref fails here, before the lock would create a missing store
        st.resolve(r)
    with st.lock():  # gc waits, so nothing is deleted between resolving and reading
        digests = [st.resolve(r) for r in refs]
        current = st.refs()
        names = {r: d for r, d in zip(refs, digests) if current.get(r) == d}  # the refs given by name
        data = bundle_bytes(st, digests, names)
    write_bytes_atomic(out, data)
    note(f"wrote {out}: {len(set(digests))} object(s) asked for, with what they use, and {len(names)} name(s)")
    for d in dict.fromkeys(digests):
        emit(d)


@app.command("import")
def import_(
    bundle: Annotated[Path, typer.Argument(help="A bundle written by 'phctl store export'.")],
    store: StoreOption = None,
    force: Annotated[bool, typer.Option("--force", help="Move names that already name other objects here.")] = False,
) -> None:
    """Add a bundle's objects and names to the store, after checking every object against its hash."""
    from ..errors import InvalidInputError
    from ..io.bundle import import_bundle, read_bundle

    try:
        data = bundle.read_bytes()
    except OSError as e:
        raise InvalidInputError(f"cannot read {bundle}: {e.strerror or e}") from None
    objects, names = read_bundle(data, str(bundle))
    st = open_store(store)
    new = import_bundle(st, objects, names, force=force)
    note(f"imported {len(objects)} object(s) ({new} new) and {len(names)} name(s) into {st.root}")
    for n, d in names.items():
        note(f"  {n} -> {d[:12]}")
    for d in objects:
        emit(d)
