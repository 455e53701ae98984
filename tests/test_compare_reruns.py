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


def gains_of(path):
    return compare_reruns.gains(compare_reruns.headline(path), "naive")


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


def test_spread_across_three_runs_over_the_cells_all_hold(tmp_path):
    """Three runs: per scheme, each run's average over the cells every run holds, the SD across runs (n - 1),
    one run's eval SE (rms over runs) and the spread left after it; a scheme one run lacks drops out."""
    paths = [tmp_path / f"{n}.csv" for n in "abc"]
    _write(paths[0], [("x", "naive", 1, 1, 0.5, 0.03), ("x", "naive", 2, 2, 0.3, 0.04),
                      ("x", "rtc", 1, 1, 0.9, 0.01)])
    _write(paths[1], [("x", "naive", 1, 1, 0.6, 0.03), ("x", "naive", 2, 2, 0.4, 0.04)])  # no rtc
    _write(paths[2], [("x", "naive", 1, 1, 0.9, 0.03), ("x", "naive", 2, 2, 0.5, 0.04),
                      ("x", "naive", 3, 3, 0.1, 0.01),  # d = 3 and task y: not in every run
                      ("y", "naive", 1, 1, 0.2, 0.01)])
    (row,) = compare_reruns.spread([compare_reruns.headline(p) for p in paths])
    assert row["scheme"] == "naive" and row["cells"] == 2 and row["task"] is None
    assert row["runs"] == pytest.approx([0.4, 0.5, 0.7]) and row["mean"] == pytest.approx(1.6 / 3)
    sd = math.sqrt(sum((x - 1.6 / 3) ** 2 for x in (0.4, 0.5, 0.7)) / 2)
    se = math.sqrt(0.03**2 + 0.04**2) / 2  # the same in every run, so also their rms
    assert row["sd"] == pytest.approx(sd) and row["se"] == pytest.approx(se)
    assert row["train_sd"] == pytest.approx(math.sqrt(sd**2 - se**2))
    out = tmp_path / "s.md"
    compare_reruns.main([*map(str, paths), "--names", "r1", "r2", "r3", "--out", str(out)])
    assert f"| naive | 2 | 0.400 | 0.500 | 0.700 | 0.533 | {sd:.3f} | {se:.3f} |" in out.read_text()


def test_spread_by_level_takes_the_runs_that_hold_each_level(tmp_path):
    """--by-level: a level two runs hold gets a row over those two; one only a single run holds gets none;
    runs that agree to the last digit leave no training spread (clamped at 0, not imaginary)."""
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    _write(a, [("x", "naive", 1, 1, 0.5, 0.03), ("x", "rtc", 1, 1, 0.7, 0.03), ("z", "naive", 1, 1, 0.1, 0.01)])
    _write(b, [("x", "naive", 1, 1, 0.5, 0.02), ("x", "rtc", 1, 1, 0.9, 0.03), ("y", "naive", 1, 1, 0.2, 0.01)])
    rows = compare_reruns.spread([gains_of(a), gains_of(b)], by_level=True)
    assert [(r["task"], r["scheme"]) for r in rows] == [("x", "rtc")]
    assert rows[0]["runs"] == pytest.approx([0.2, 0.4]) and rows[0]["sd"] == pytest.approx(math.sqrt(0.02))
    rows = compare_reruns.spread([compare_reruns.headline(a), compare_reruns.headline(b)], by_level=True)
    naive_x = next(r for r in rows if r["scheme"] == "naive")
    assert naive_x["task"] == "x" and naive_x["sd"] == 0 and naive_x["train_sd"] == 0
    out = tmp_path / "l.md"
    compare_reruns.main([str(a), str(b), "--vs", "naive", "--by-level", "--out", str(out)])
    assert out.read_text().splitlines()[2].startswith("| x | rtc | 1 | +0.200 | +0.400 | +0.300 |")


def test_spread_arguments_are_checked(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    _write(a, [("x", "naive", 1, 1, 0.8, 0.03)])
    _write(b, [("y", "naive", 1, 1, 0.8, 0.03)])
    with pytest.raises(SystemExit, match="--names: 1 names for 2 csv files"):
        compare_reruns.main([str(a), str(b), "--names", "only"])
    with pytest.raises(SystemExit, match="--by-level needs two csv files"):
        compare_reruns.main([str(a), "--by-level"])
    with pytest.raises(SystemExit, match="no task in two of them"):
        compare_reruns.main([str(a), str(b), "--by-level"])
    with pytest.raises(SystemExit, match="share no task"):
        compare_reruns.main([str(a), str(b), str(a)])


def test_tasks_keeps_only_the_named_tasks(tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    _write(a, [("x", "naive", 1, 1, 0.8, 0.03), ("y", "naive", 1, 1, 0.2, 0.01)])
    _write(b, [("x", "naive", 1, 1, 0.6, 0.03), ("y", "naive", 1, 1, 0.2, 0.01)])
    out = tmp_path / "t.md"
    compare_reruns.main([str(a), str(b), "--tasks", "x", "--out", str(out)])
    assert "| naive | 1 | 0.800 | 0.600 | -0.200 |" in out.read_text()
    with pytest.raises(SystemExit, match="--tasks: w, z in none of the csv files"):
        compare_reruns.main([str(a), str(b), "--tasks", "x,z,w"])


def test_plot_and_paper(tmp_path):
    """--plot draws the spread of three runs or more; --paper marks Table I (REFERENCE §5): ACNet .79 and
    naive .61, so a gain of +.18."""
    paths = [tmp_path / f"{n}.csv" for n in "abc"]
    for p, g in zip(paths, (0.1, 0.2, 0.3)):
        _write(p, [("x", "naive", 1, 1, 0.5, 0.03), ("x", "acnet", 1, 1, 0.5 + g, 0.03)])
    png = tmp_path / "s.png"
    compare_reruns.main([*map(str, paths), "--vs", "naive", "--plot", str(png), "--paper"])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ref = compare_reruns.paper_ref("naive")
    assert ref["acnet"] == pytest.approx(0.18) and ref["training_rtc"] == pytest.approx(0.19)
    assert compare_reruns.paper_ref(None)["naive"] == pytest.approx(0.61)
    with pytest.raises(SystemExit, match="Table I has no bid row"):
        compare_reruns.paper_ref("bid")
    with pytest.raises(SystemExit, match="--plot draws the spread over all tasks"):
        compare_reruns.main([*map(str, paths[:2]), "--plot", str(png)])
    with pytest.raises(SystemExit, match="give --plot too"):
        compare_reruns.main([*map(str, paths), "--paper"])
