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


def _g(task, scheme, d, e, success, se):
    return {"task": task, "scheme": scheme, "d": d, "e": e, "success": success, "success_se": se}


def test_gap_is_per_cell_difference_with_its_noise_bar_on_cells_every_level_holds():
    rows = [_g("x", "acnet", 1, 1, 0.5, 0.03), _g("x", "naive", 1, 1, 0.8, 0.04),
            _g("y", "acnet", 1, 1, 0.9, 0.0), _g("y", "naive", 1, 1, 0.7, 0.0),
            _g("x", "acnet", 1, 2, 0.6, 0.0), _g("x", "naive", 1, 2, 0.5, 0.0),  # y lacks (1, 2): blank
            _g("y", "acnet", 1, 3, 0.6, 0.0)]                                     # no naive cell: not a gap
    g = grid_means.gap(rows, "acnet", "naive")
    assert set(g) == {(1, 1), (1, 2)}
    assert g[(1, 1)]["x"] == (pytest.approx(-0.3), pytest.approx(0.05))
    md = grid_means.gap_md(g, {"x", "y"}, "acnet", "naive", level_d=1).splitlines()
    # mean of -0.3 and +0.2, 2 x SE = 2 x sqrt(0.05^2 + 0) / 2
    assert md[2:5] == ["| d \\ e | 1 |", "|---|---|", "| 1 | -0.050 (0.050) |"]
    assert md[-2:] == ["| x | -0.300 (0.100) |", "| y | +0.200 (0.000) |"]
    with pytest.raises(SystemExit, match="--level-d 2"):
        grid_means.gap_md(g, {"x", "y"}, "acnet", "naive", level_d=2)


def _csv(tmp_path, cells):
    """A sweep.csv of (task, d, e, success) naive cells."""
    from acnet_jax import sweep
    p = tmp_path / "sweep.csv"
    sweep.write_csv([dict(benchmark="kinetix", task=t, scheme="naive", d=d, e=e, H=8, episodes=4,
                          success=s, success_se=0.1, jerk=0.0, handoff_jump=0.0, mean_length=1.0)
                     for t, d, e, s in cells], p)
    return p


def test_gap_names_a_scheme_the_sweep_lacks(tmp_path):
    p = _csv(tmp_path, [("x", 1, 1, 0.5)])
    with pytest.raises(SystemExit, match="'acnet' is not in"):
        grid_means.main([str(p), "--gap", "acnet"])
    with pytest.raises(SystemExit, match="--level-d 1 needs --gap"):
        grid_means.main([str(p), "--level-d", "1"])


def test_tasks_keeps_only_the_named_levels(tmp_path, capsys):
    p = _csv(tmp_path, [("x", 1, 2, 0.8), ("y", 1, 2, 0.0)])
    grid_means.main([str(p)])
    assert "| naive | 1 | 0.400 |" in capsys.readouterr().out
    grid_means.main([str(p), "--tasks", "x"])
    assert "| naive | 1 | 0.800 |" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="--tasks: z not in"):
        grid_means.main([str(p), "--tasks", "x,z"])
