"""XLA's CPU threads: one thread for small training steps, never passed on, the same bits."""

import os

import pytest
from helpers import run_cli
from helpers.scripts import run_script


def test_one_thread_is_asked_for_small_steps_only_and_not_passed_on(monkeypatch):
    import phctl._runtime.parallel as parallel

    seen = []
    monkeypatch.setattr(parallel.jax, "devices", lambda: seen.append(os.environ.get("PJRT_NPROC")))
    monkeypatch.delenv("PJRT_NPROC", raising=False)
    monkeypatch.delenv("NPROC", raising=False)
    parallel.request_one_thread_for_small_steps(32)
    assert seen == ["1"]
    assert "PJRT_NPROC" not in os.environ
    parallel.request_one_thread_for_small_steps(parallel.ONE_THREAD_MAX_ROWS + 1)  # large steps keep the pool
    monkeypatch.setenv("NPROC", "4")  # the user's own setting wins
    parallel.request_one_thread_for_small_steps(32)
    assert seen == ["1"]
    assert os.environ["NPROC"] == "4"


@pytest.mark.slow  # about 30 s: three trainings in fresh processes
@pytest.mark.skipif(not os.path.isdir("/proc/self/task"), reason="counts threads through /proc")
def test_small_training_steps_run_on_one_xla_thread_and_give_the_same_bits(cli, small_data, tmp_path, monkeypatch):
    from phctl._runtime.parallel import core_count

    monkeypatch.delenv("PJRT_NPROC", raising=False)
    monkeypatch.delenv("NPROC", raising=False)
    p = run_script("xla_threads.py")
    assert p.returncode == 0, p.stderr
    if int(p.stdout) == 0:
        pytest.skip("this XLA names its CPU threads differently")
    assert int(p.stdout) == 1
    # One thread (this process, see conftest) or the pool (a fresh process told so): the same
    # model, so the same object.
    common = ("train", "--data", small_data["dir"] / "s1.h5", "--steps", "60", "--batch-size", "8", "-q")
    one = cli(*common, "--store", tmp_path / "a")
    monkeypatch.setenv("PJRT_NPROC", str(core_count()))  # the user's own setting wins
    pool = run_cli(*common, "--store", tmp_path / "b")
    assert one[0] == pool[0] == 0, one[2] + pool[2]
    assert one[1].split()[-1] == pool[1].split()[-1]
