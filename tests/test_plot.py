"""`phctl rollout --plot`, phctl.io.plot, and the plotting pieces of examples/reproduce.py."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, load_module

PNG = b"\x89PNG\r\n\x1a\n"


def _files(d: Path) -> set[str]:
    return {p.name for p in d.iterdir()}


def test_rollout_plot_writes_a_png(cli, small_data, tmp_path):
    d, store = small_data["dir"], ("--store", small_data["store"])
    out = tmp_path / "s2.png"
    code, stdout, err = cli("rollout", "m2", "--data", d / "s2.h5", "--plot", out, "--json", *store)
    assert code == 0, err
    assert out.read_bytes()[:8] == PNG
    assert json.loads(stdout)["one_step_error"] > 0
    np.save(tmp_path / "C.npy", small_data["C"])
    assert cli("compose", "m1", "m2", "--coupling", tmp_path / "C.npy", "--name", "plot-known", *store)[0] == 0
    code, _, err = cli(
        "rollout", "plot-known", "--data", d / "c.h5", "--plot", tmp_path / "c.png", "--plot-trajectory", "3", *store
    )
    assert code == 0, err
    assert (tmp_path / "c.png").read_bytes()[:8] == PNG
    assert _files(tmp_path) == {"s2.png", "C.npy", "c.png"}  # no temporaries left behind


@pytest.mark.parametrize(
    ("extra", "message", "expected"),
    [
        (("--plot", "{t}/fig.txt"), "ending in .png", 3),
        (("--plot", "{t}/fig.png", "--plot-trajectory", "8"), "out of range", 2),
        (("--plot", "{t}/fig.png", "--plot-trajectory", "-1"), "out of range", 2),
        (("--plot-trajectory", "1"), "needs --plot", 2),
        (("--plot", "{t}/nodir/fig.png"), "does not exist", 8),  # cannot be written
    ],
)
def test_rollout_plot_errors_write_nothing(cli, small_data, tmp_path, extra, message, expected):
    extra = [a.format(t=tmp_path) for a in extra]
    code, out, err = cli("rollout", "m1", "--data", small_data["dir"] / "s1.h5", *extra, "--store", small_data["store"])
    assert code == expected, err
    assert out == "", out
    assert message in err, err
    assert err.count("\n") == 1, err
    assert _files(tmp_path) == set()


def test_missing_matplotlib_is_a_clear_error(cli, small_data, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    code, _, err = cli(
        "rollout",
        "m1",
        "--data",
        small_data["dir"] / "s1.h5",
        "--plot",
        tmp_path / "f.png",
        "--store",
        small_data["store"],
    )
    assert code == 3
    assert "install phctl[plot]" in err
    assert _files(tmp_path) == set()


def test_failed_figure_leaves_the_old_file(tmp_path):
    from phctl.io.plot import pyplot, save_figure

    target = tmp_path / "f.png"
    target.write_bytes(b"old")
    fig = pyplot().figure()
    fig.savefig = lambda *a, **k: (_ for _ in ()).throw(RuntimeError("disk on fire"))
    with pytest.raises(RuntimeError):
        save_figure(fig, target)
    assert target.read_bytes() == b"old"
    assert _files(tmp_path) == {"f.png"}


def test_reproduce_figure_pieces(tmp_path):
    """The figure-writing pieces of examples/reproduce.py on synthetic numbers (no training)."""
    rep = load_module(ROOT / "examples" / "reproduce.py")
    a = rep.parse_args([str(tmp_path), "--seeds", "3", "--steps", "50", "--transitions", "4,16"])
    assert a.transitions == [4, 16]
    assert a.baseline_seeds == 3
    assert a.baseline_steps == 50
    rng = np.random.default_rng(0)
    steps = [0, 25, 50]
    runs = [{k: list(rng.uniform(1e-4, 1e-2, 3)) for k in ("sub1", "sub2", "composite")} for _ in range(3)]
    final = rep.figure2(tmp_path, runs, steps)
    assert final["composite"]["median"] == pytest.approx(np.median([r["composite"][-1] for r in runs]))
    table = {k: rng.uniform(1e-4, 1e-2, (2, 2)).tolist() for k in ("composition", "monolithic", "monolithic_true_J")}
    e = rep.figure_e(tmp_path, table, [4, 16], [1e-4, 2e-4], 1e-2)
    assert e["composition"]["median"] == pytest.approx(np.median(table["composition"], axis=0).tolist())
    for name in ("fig2_losses", "fige_data_efficiency"):
        assert (tmp_path / f"{name}.png").read_bytes()[:8] == PNG
        assert (tmp_path / f"{name}.csv").read_text().count("\n") > 1
        json.loads((tmp_path / f"{name}.json").read_text())
