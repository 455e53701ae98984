"""experiments/compare_reruns.py: averages over the shared headline cells, and the noise bar of their difference."""
import csv
import math

import pytest

from acnet_jax import sweep
from experiments import compare_reruns


def _write(path, cells):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=sweep.COLUMNS)
        w.writeheader()
        for task, scheme, d, e, succ, se in cells:
            w.writerow({"benchmark": "t", "task": task, "scheme": scheme, "d": d, "e": e, "H": 8, "episodes": 100,
                        "success": succ, "success_se": se, "jerk": 0, "handoff_jump": 0, "mean_length": 1})


def test_compare_uses_shared_headline_cells_only(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    _write(a, [("x", "naive", 0, 1, 0.9, 0.01), ("x", "naive", 1, 1, 0.8, 0.03), ("x", "naive", 2, 2, 0.6, 0.04),
               ("x", "naive", 2, 3, 0.1, 0.01),   # e != max(1, d): not a headline cell
               ("x", "acnet", 1, 1, 0.7, 0.02)])  # b has no acnet: left out
    _write(b, [("x", "naive", 0, 1, 0.2, 0.01), ("x", "naive", 1, 1, 0.7, 0.03), ("x", "naive", 2, 2, 0.4, 0.04),
               ("y", "naive", 1, 1, 0.0, 0.01)])  # task y only in b: not shared
    (row,) = compare_reruns.compare(compare_reruns.headline(a), compare_reruns.headline(b))
    assert row["scheme"] == "naive" and row["cells"] == 2
    assert row["a"] == pytest.approx(0.7) and row["b"] == pytest.approx(0.55) and row["diff"] == pytest.approx(-0.15)
    assert row["se"] == pytest.approx(math.sqrt(2 * 0.03**2 + 2 * 0.04**2) / 2)
    assert "| naive | 2 | 0.700 | 0.550 | -0.150 | 0.071 |" in compare_reruns.table_md([row])


def test_gains_over_a_scheme_pair_cells(tmp_path):
    """--vs naive: each cell minus naive's at the same (task, d); cells naive lacks and naive itself drop out."""
    p = tmp_path / "a.csv"
    _write(p, [("x", "naive", 1, 1, 0.5, 0.03), ("x", "rtc", 1, 1, 0.8, 0.04), ("x", "rtc", 2, 2, 0.9, 0.01)])
    g = compare_reruns.gains(compare_reruns.headline(p), "naive")
    assert list(g) == [("rtc", "x", 1)]
    assert g[("rtc", "x", 1)] == pytest.approx((0.3, 0.05))
    out = tmp_path / "t.md"
    compare_reruns.main([str(p), str(p), "--vs", "naive", "--out", str(out)])
    assert "| rtc | 1 | 0.300 | 0.300 | +0.000 | 0.141 |" in out.read_text() and "gain over naive" in out.read_text()
    with pytest.raises(SystemExit, match="--vs bid: .* no headline cell"):
        compare_reruns.main([str(p), str(p), "--vs", "bid"])


def test_one_sweep_alone_gives_each_schemes_average_and_noise_bar(tmp_path):
    """Without B: per scheme over its d > 0 headline cells, the mean and 2 x its SE; --vs makes it gains."""
    p = tmp_path / "a.csv"
    _write(p, [("x", "naive", 0, 1, 0.9, 0.01), ("x", "naive", 1, 1, 0.5, 0.03), ("x", "naive", 2, 2, 0.3, 0.04),
               ("x", "rtc", 1, 1, 0.8, 0.04), ("x", "rtc", 2, 2, 0.6, 0.03)])
    rows = compare_reruns.averages(compare_reruns.headline(p))
    assert [(r["scheme"], r["cells"]) for r in rows] == [("naive", 2), ("rtc", 2)]  # d = 0 left out
    assert rows[0]["mean"] == pytest.approx(0.4) and rows[0]["se"] == pytest.approx(0.025)
    out = tmp_path / "g.md"
    compare_reruns.main([str(p), "--vs", "naive", "--out", str(out)])
    assert "| rtc | 2 | +0.300 | 0.071 |" in out.read_text() and "gain over naive" in out.read_text()
    compare_reruns.main([str(p), "--out", str(out)])  # success rates: unsigned
    assert "| naive | 2 | 0.400 | 0.050 |" in out.read_text() and "+" not in out.read_text()


def test_a_sweep_with_one_e_per_cell_keeps_it(tmp_path):
    """The testbed sweeps one fixed e: all its rows are headline cells."""
    p = tmp_path / "a.csv"
    _write(p, [("x", "naive", d, 4, 0.5, 0.01) for d in range(4)])
    assert sorted(compare_reruns.headline(p)) == [("naive", "x", d) for d in range(4)]


def test_no_shared_task_is_an_error(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    _write(a, [("x", "naive", 1, 1, 0.8, 0.03)])
    _write(b, [("y", "naive", 1, 1, 0.8, 0.03)])
    with pytest.raises(SystemExit, match="share no task"):
        compare_reruns.main([str(a), str(b)])


def test_a_file_that_is_no_sweep_csv_is_named(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("task,scheme,d\nx,naive,1\n")
    with pytest.raises(SystemExit, match="bad.csv: not a sweep.csv .*e, success, success_se"):
        compare_reruns.headline(bad)
