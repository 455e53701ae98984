"""experiments/gap_probe.py: car_launch's gap as the level file gives it, and what a straight drive reaches."""
import numpy as np
import pytest

from envs.kinetix import KinetixEnv
from experiments import gap_probe


def test_geometry_is_the_level_files_platforms():
    # car_launch.json: chassis polygon 6 (wheels on joints 0-1, motor action 0); start platform polygon 4 at
    # x 1.17 +- 0.62, top 2.58 + 0.13; the goal's platform polygon 5 at x 3.37 +- 0.62, top 2.18 + 0.13
    g = gap_probe.geometry(KinetixEnv("car_launch"))
    assert (g["chassis"], g["motor"], g["start"], g["end"], g["right"]) == (6, 0, 4, 5, True)
    np.testing.assert_allclose([g["edge"], g["far_edge"], g["gap"], g["drop"]], [1.79, 2.75, 0.96, 0.40], atol=0.01)
    with pytest.raises(ValueError, match="h17_unicycle: the car and the goal stand on one platform"):
        gap_probe.geometry(KinetixEnv("h17_unicycle"))


def test_crossing_reads_the_edge_step_and_the_reach_above_the_goal():
    geo = {"edge": 1.0, "right": True, "goal_top": 2.0}
    pos = np.array([[0.5, 2.5], [0.9, 2.5], [1.2, 2.4], [1.6, 2.1], [1.9, 1.0]])
    vel = np.array([[1.0, 0], [2.0, 0], [3.0, 0], [3.0, -1], [3.0, -2]])
    assert gap_probe.crossing(geo, pos, vel) == {"t": 2, "vx": 3.0, "reach": pytest.approx(0.6)}
    assert gap_probe.crossing(geo, pos[:2], vel[:2])["t"] is None  # never past the edge


def test_a_straight_drive_falls_short_of_the_goal_platform(tmp_path):
    """The wheels at full speed from the start leave the edge slower than a point needs and never reach the
    goal's platform above its top; the launch section runs the arm both ways."""
    out = tmp_path / "gap.md"
    png = tmp_path / "launch.png"
    gap_probe.main(["car_launch", "--steps", "60", "--max-back", "0", "--max-on", "2", "--episodes", "4",
                    "--frames", str(png), "--out", str(out)])
    text = out.read_text()
    assert "| -1 | none |" in text and not png.exists() and "pictured" not in text  # no hit, so no picture
    row = next(ln for ln in text.splitlines() if ln.startswith("| 0 |"))
    t, vx, reach, lands = [c.strip() for c in row.strip("|").split("|")[1:]]
    assert 0 < int(t) < 60 and 0 < float(vx) < 3.36 and float(reach) < 0.96 and lands == "False"
    # the launch plans: the arm (motor dim 1) both ways, onsets 0-2, each row naming its hits or none
    assert "the arm (motor dim 1) at +-1 from step s = 0..2" in text
    assert [ln.split("|")[1].strip() for ln in text.splitlines() if ln.startswith(("| -1 |", "| +1 |"))] == ["-1", "+1"]
    with pytest.raises(SystemExit, match="--steps 0 and --episodes 8 must be >= 1"):
        gap_probe.main(["car_launch", "--steps", "0", "--episodes", "8", "--out", str(tmp_path / "bad.md")])
    assert not (tmp_path / "bad.md").exists()
