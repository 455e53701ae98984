"""experiments/grid_means.py: only off-headline cells with d > 0, and only cells that every level holds."""
import pytest

from experiments import grid_means


def _r(task, scheme, d, e, success):
    return {"task": task, "scheme": scheme, "d": d, "e": e, "success": success}


def test_grid_means_counts_off_headline_cells_on_every_level():
    rows = [_r("x", "naive", 1, 1, 0.0), _r("x", "naive", 0, 3, 0.0),  # headline, d = 0: not grid cells
            _r("x", "naive", 1, 2, 0.8), _r("y", "naive", 1, 2, 0.4),
            _r("x", "naive", 2, 3, 0.6), _r("y", "naive", 2, 3, 0.2),
            _r("x", "naive", 1, 3, 0.9),                               # y lacks it: left out
            _r("x", "bid", 1, 2, 1.0)]                                  # no bid cell on both levels
    (m,) = grid_means.grid_means(rows)
    assert m["scheme"] == "naive" and m["cells"] == 2 and m["success"] == pytest.approx((0.6 + 0.4) / 2)
    assert grid_means.table_md([m], 2).splitlines()[2] == "| naive | 2 | 0.500 |"
