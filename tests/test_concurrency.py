"""Eight writers and a garbage collector on one store at once."""

import subprocess
import sys
import time

import pytest
from helpers.models import make_model

from phctl.io.models import load_model
from phctl.io.store import Store


# Both slow (about 45 s and more): concurrent writers are also exercised by test_crash.py's
# random kills and by benchmarks/stress_store.py.
@pytest.mark.parametrize("workers", [pytest.param(4, marks=pytest.mark.slow), pytest.param(8, marks=pytest.mark.slow)])
def test_concurrent_trainers_and_gc_share_a_store(small_data, tmp_path, workers):
    """``workers`` trainers (half writing one name) and a gc loop; 8 with ``-m slow``."""
    d = small_data["dir"]
    store = tmp_path / "store"
    procs = []
    half = workers // 2
    for i in range(workers):
        data = d / ("s1.h5" if i % 2 == 0 else "s2.h5")
        name = "shared" if i < half else f"own{i}"
        procs.append(
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "phctl",
                    "train",
                    "--data",
                    str(data),
                    "--steps",
                    "50",
                    "--seed",
                    str(i % 3),
                    "--store",
                    str(store),
                    "--name",
                    name,
                    "-q",
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
        )
    gc_runs = 0
    while gc_runs == 0 or any(p.poll() is None for p in procs):  # at least one gc, however fast the writers
        r = subprocess.run([sys.executable, "-m", "phctl", "store", "gc", "--store", str(store)], capture_output=True)
        assert r.returncode == 0
        gc_runs += 1
        time.sleep(1.5)
    results = [(p.wait(), *p.communicate()) for p in procs]
    assert all(code == 0 for code, _, _ in results), [err for _, _, err in results]
    hashes = [out.split()[-1] for _, out, _ in results]
    st = Store(store)
    assert st.verify() == []
    refs = st.refs()
    assert refs["shared"] in hashes[:half]
    for i in range(half, workers):
        assert refs[f"own{i}"] == hashes[i]
    for digest in refs.values():
        load_model(st, digest)
    # Same data, seed and options in two processes (i = 0 and i = 6 with seeds i % 3): the same object.
    if workers >= 7:
        assert hashes[0] == hashes[6]
    assert gc_runs >= 1
    # A final gc keeps every named object.
    subprocess.run(
        [sys.executable, "-m", "phctl", "store", "gc", "--store", str(store)], check=True, capture_output=True
    )
    assert set(refs.values()) <= set(st.list_objects())


def test_gc_waits_for_a_writer_holding_the_lock(tmp_path, monkeypatch):
    """An object written but not yet named survives a gc that starts in between."""
    import fcntl
    import threading

    from phctl.io.models import collect_garbage, encode_phnn

    st = Store(tmp_path)
    data = encode_phnn(make_model(), {})
    done = {}
    tried = threading.Event()
    flock = fcntl.flock

    def collector():
        done["deleted"] = collect_garbage(st).deleted

    def watched_flock(fd, operation):
        """The collector's exclusive lock is first tried without waiting, which fails exactly when
        another holder has the lock (the kernel's answer, not a timing), then waited for."""
        if threading.current_thread() is t and operation & fcntl.LOCK_EX:
            try:
                flock(fd, operation | fcntl.LOCK_NB)
            except BlockingIOError:
                done["had_to_wait"] = True
                tried.set()
            else:
                done["had_to_wait"] = False
                tried.set()
                return
        flock(fd, operation)

    monkeypatch.setattr(fcntl, "flock", watched_flock)
    t = threading.Thread(target=collector)
    with st.lock():
        digest = st.put(data)
        t.start()
        assert tried.wait(60)
        assert done["had_to_wait"]  # gc found the exclusive lock taken by this writer, and waits on it
        assert "deleted" not in done  # it cannot get past the lock while the writer holds it
        st.set_ref("kept", digest)
    t.join(60)
    assert not t.is_alive()
    assert done["deleted"] == []
    assert st.path_of(digest).is_file()
