"""Names that move: every writer says what a name held before, and concurrent writers all succeed."""

import shutil
import threading

from helpers.models import make_model

from phctl.io.models import encode_phnn
from phctl.io.store import Store


def test_concurrent_writers_of_one_name_each_see_what_they_replaced(tmp_path):
    """Eight threads move one name, each to its own object: the moves form one chain.

    Each writer's 'before' is the name's value just before its own write, so exactly one
    writer saw the name new (None), every other one replaced a hash another writer wrote,
    and the name ends on the one hash that nobody replaced.
    """
    st = Store(tmp_path)
    digests = [st.put(encode_phnn(make_model(i), {})) for i in range(8)]
    barrier = threading.Barrier(len(digests))
    befores: dict[str, str | None] = {}

    def write(digest):
        writer = Store(tmp_path)  # one Store a writer, as separate commands would have
        barrier.wait()
        befores[digest] = writer.set_ref("shared", digest)

    threads = [threading.Thread(target=write, args=(d,)) for d in digests]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert sorted(befores) == sorted(digests)
    assert list(befores.values()).count(None) == 1
    replaced = [b for b in befores.values() if b is not None]
    assert len(set(replaced)) == len(replaced) == len(digests) - 1  # each hash replaced at most once
    (last,) = set(digests) - set(replaced)
    assert st.resolve("shared") == last


def test_set_ref_records_only_real_moves(tmp_path):
    st = Store(tmp_path)
    a, b = (st.put(encode_phnn(make_model(i), {})) for i in (0, 1))
    assert st.set_ref("x", a) is None
    assert st.set_ref("x", a) == a  # the same object again: not a move
    assert st.set_ref("x", b) == a
    assert st.moved == [("x", a, b)]


def test_train_name_over_an_existing_name_says_it_moved(cli, small_data, tmp_path):
    store = tmp_path / "store"
    shutil.copytree(small_data["store"], store)
    before = Store(store).resolve("m1")
    args = (
        "train",
        "--data",
        small_data["dir"] / "s1.h5",
        "--steps",
        "20",
        "--store",
        store,
        "--name",
        "m1",
        "--seed",
        "9",
    )
    code, out, err = cli(*args)
    assert code == 0, err
    after = out.split()[-1]
    assert after != before
    assert f"moved name m1 from {before[:12]} to {after[:12]}" in err
    code, out, err = cli(*args)  # the same bits again: the name stays, and nothing says it moved
    assert code == 0, err
    assert out.split()[-1] == after
    assert "moved name" not in err


def test_compose_name_over_an_existing_name_says_it_moved(cli, small_data, tmp_path):
    store = tmp_path / "store"
    shutil.copytree(small_data["store"], store)
    C = small_data["dir"] / "C.npy"
    code, out, err = cli("compose", "m1", "m2", "--coupling", C, "--name", "pair", "--store", store)
    assert code == 0, err
    first = out.split()[-1]
    code, out, err = cli("compose", "m2", "m1", "--coupling", C, "--name", "pair", "--store", store)
    assert code == 0, err
    assert f"moved name pair from {first[:12]} to {out.split()[-1][:12]}" in err
