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
