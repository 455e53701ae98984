"""Figures (acnet_jax/plots.py): each writes a readable PNG, and the grid figure is drawn only for a grid."""
import os

import matplotlib.figure
import matplotlib.image as mpimg
import pytest

from acnet_jax import plots


def _row(scheme, d, e, success):
    return {"scheme": scheme, "d": d, "e": e, "success": success, "success_se": 0.01}


def _headline(schemes=("naive", "acnet")):
    # sync runs d = 0 at every e the headline uses (e = max(1, d)) and its rows repeat over d <= e
    rows = [_row("sync", d, e, 0.9) for e in range(1, 5) for d in range(e + 1)]
    return rows + [_row(s, d, max(1, d), 0.8 - 0.1 * d) for s in schemes for d in range(5)]


def test_success_vs_horizon_needs_a_grid(tmp_path):
    path = tmp_path / "h.png"
    # headline only: each async scheme has one e per d (sync's repeats at e = 1..4 must not count as a grid)
    assert plots.success_vs_horizon(_headline(), path, "t") is False and not path.exists()
    grid = _headline() + [_row(s, d, e, 0.5) for s in ("naive", "acnet") for d in (0, 1) for e in range(2, 8 - d)]
    assert plots.success_vs_horizon(grid, path, "t") is True
    img = mpimg.imread(path)
    # two panels (d = 0, 1) side by side: wider than tall, and not blank
    assert img.shape[1] > 1.5 * img.shape[0] and img[..., :3].std() > 0.05


def test_success_vs_delay_writes_png(tmp_path):
    path = tmp_path / "s.png"
    plots.success_vs_delay(_headline(), path, "t")
    assert mpimg.imread(path).shape[2] in (3, 4)


def test_a_failed_plot_leaves_the_last_png_whole(tmp_path, monkeypatch):
    path = tmp_path / "s.png"
    plots.success_vs_delay(_headline(), path, "t")
    before = path.read_bytes()

    def half_then_fail(self, fname, **kw):  # a write cut off part way (disk full, a killed run)
        f = open(fname, "wb") if isinstance(fname, (str, os.PathLike)) else fname
        f.write(before[:100])
        f.flush()
        raise OSError("disk full")

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", half_then_fail)
    with pytest.raises(OSError, match="disk full"):
        plots.success_vs_delay(_headline(("naive",)), path, "t")
    assert path.read_bytes() == before  # savefig(path) in place would have left 100 bytes of PNG
    assert [p.name for p in tmp_path.iterdir()] == ["s.png"]  # no temp file left behind


def test_throughput_draws_the_env_only_line_and_the_scheme_points(tmp_path):
    path = tmp_path / "t.png"
    plots.throughput({512: 2e5, 4096: 3e5}, {"naive": (2048, 2.5e5), "bid": (512, 5e4)}, path, "t")
    img = mpimg.imread(path)
    assert img.shape[2] in (3, 4) and img[..., :3].std() > 0.05
    plots.throughput({}, {"rtc": (1024, 1e5)}, tmp_path / "only_schemes.png", "t")  # a --sizes 0 run
    assert (tmp_path / "only_schemes.png").stat().st_size > 0


def test_across_runs_draws_every_runs_value_once_in_the_legend(tmp_path, monkeypatch):
    """A dot per run value (a run lacking a scheme draws none), a mean +- SD bar per scheme, a star where the
    reference has the scheme, and each legend entry once."""
    rows = [{"scheme": "rtc", "runs": [0.05, 0.07, None], "mean": 0.06, "sd": 0.014},
            {"scheme": "acnet", "runs": [0.03, 0.02, 0.04], "mean": 0.03, "sd": 0.01}]
    drawn = []
    monkeypatch.setattr(plots, "_save", lambda fig, path: drawn.append(fig))
    plots.across_runs(rows, ["a", "b", "c"], tmp_path / "r.png", "t", "gain", ref={"acnet": 0.18}, zero=True)
    (ax,) = drawn[0].axes
    dots = [ln for ln in ax.lines if ln.get_marker() == "o"]
    assert sorted(float(ln.get_ydata()[0]) for ln in dots) == sorted([0.05, 0.07, 0.03, 0.02, 0.04])
    stars = [ln for ln in ax.lines if ln.get_marker() == "*"]
    assert [(float(s.get_xdata()[0]), float(s.get_ydata()[0])) for s in stars] == [(1.0, 0.18)]
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert sorted(legend) == sorted(["a", "b", "c", "mean +- SD across runs", "paper"])  # each once
    monkeypatch.undo()  # and drawn for real
    plots.across_runs(rows, ["a", "b", "c"], tmp_path / "r.png", "t", "gain")
    assert mpimg.imread(tmp_path / "r.png")[..., :3].std() > 0.05
