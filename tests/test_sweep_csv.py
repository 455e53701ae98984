"""sweep.csv writing: the values read back, and a write that fails leaves the last csv whole."""
import pytest

from acnet_jax import sweep


def _row(scheme, d, success):
    return {"benchmark": "kinetix", "task": "lv", "scheme": scheme, "d": d, "e": max(1, d), "H": 8, "episodes": 512,
            "success": success, "success_se": 0.01, "jerk": 1.0, "handoff_jump": 1.5, "mean_length": 200.0}


def test_csv_round_trip_keeps_six_decimals(tmp_path):
    rows = [_row("naive", 1, 266 / 512), _row("acnet", 2, 1.0)]
    sweep.write_csv(rows, tmp_path / "sweep.csv")
    back = sweep.read_csv(tmp_path / "sweep.csv")
    assert [r["scheme"] for r in back] == ["naive", "acnet"]
    assert back[0]["success"] == 0.519531 and back[0]["d"] == 1 and back[1]["e"] == 2


def test_a_failed_write_leaves_the_last_csv_whole(tmp_path):
    path = tmp_path / "sweep.csv"
    sweep.write_csv([_row("naive", 1, 0.5)], path)
    bad = dict(_row("acnet", 2, 0.7), extra_column=1)  # DictWriter refuses a key outside COLUMNS mid-write
    with pytest.raises(ValueError, match="extra_column"):
        sweep.write_csv([_row("sync", 0, 1.0), bad], path)
    assert [r["scheme"] for r in sweep.read_csv(path)] == ["naive"]  # opened "w" in place, it held only "sync"
    assert [p.name for p in tmp_path.iterdir()] == ["sweep.csv"]  # no temp file left behind
