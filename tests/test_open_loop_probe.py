"""experiments/open_loop_probe.py: it searches only the action dims that move something, over their ranges."""
import numpy as np
import pytest

from envs.kinetix import KinetixEnv
from experiments import open_loop_probe


def test_bound_dims_read_from_the_level():
    # car_launch: joints 0-1 (the wheels) on motor action 0, joint 2 (the arm) on action 1; joint 3 is bound to
    # action 1 but inactive, and both thrusters are inactive
    assert open_loop_probe.bound_dims(KinetixEnv("car_launch")) == ([0, 1], [])
    # a level moved by its two thrusters alone (action dims 4, 5, after the 4 motor actions)
    assert open_loop_probe.bound_dims(KinetixEnv("h14_simple_thruster")) == ([], [4, 5])


def test_commands_are_every_bang_bang_value():
    c = open_loop_probe.commands([0, 4])  # one motor, one thruster
    assert c.shape == (6, 2)
    assert set(map(tuple, c.tolist())) == {(m, t) for m in (-1.0, 0.0, 1.0) for t in (0.0, 1.0)}
    assert np.all(c[:, 1] >= 0)  # thrusters never negative


def test_bad_segment_count_is_refused_before_any_rollout(tmp_path):
    out = tmp_path / "probe.md"
    with pytest.raises(SystemExit, match="--knots 3 must be a positive divisor of the level's max_steps 256"):
        open_loop_probe.main(["car_launch", "--knots", "3", "--out", str(out)])
    assert not out.exists()
