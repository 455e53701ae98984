"""experiments/det_stages.py: the physics step's parts saved, rerun on their saved inputs and compared."""
import numpy as np
import pytest

from experiments import det_stages

PARTS = ["manifolds", "warm start joints"]  # two cheap parts; the device runs all of them


def test_a_rerun_agrees_exactly_and_a_moved_output_is_found(tmp_path):
    """On the same machine a rerun of each saved part reproduces it exactly; a saved output moved in one env
    of three shows as that size in that part's row only, 1 env in 3; bad files and parts are refused."""
    saved = tmp_path / "s.npz"
    det_stages.main(["make", "gears", "--envs", "3", "--steps", "0", "--parts", *PARTS, "--out", str(saved)])
    z = dict(np.load(saved))
    assert [str(p) for p in z["parts"]] == PARTS and z["in/0"].shape[0] == 3 and int(z["k"]) == 0
    det_stages.main(["check", str(saved), "--label", "again", "--out", str(tmp_path / "a.md")])
    rows = (tmp_path / "a.md").read_text().splitlines()
    assert any(r.startswith("`again` against `") for r in rows)
    for part in PARTS:
        assert any(r.startswith(f"| {part} | 0 | 0% | 0 |") for r in rows), (part, rows)

    # move one float entry of env 1 in the joints' warm start output (a velocity: nonzero-size leaf)
    key = next(k for k in z if k.startswith("out/warm start joints/") and z[k].dtype == np.float32
               and z[k].ndim >= 2 and z[k][1].size)
    z[key] = z[key].copy()
    z[key].reshape(3, -1)[1, 0] += 0.5
    np.savez(tmp_path / "m.npz", **z)
    det_stages.main(["check", str(tmp_path / "m.npz"), "--out", str(tmp_path / "m.md")])
    rows = (tmp_path / "m.md").read_text().splitlines()
    assert any(r.startswith("| manifolds | 0 | 0% | 0 |") for r in rows)
    assert any(r.startswith("| warm start joints | 0.5 | 33% | 0 |") for r in rows), rows

    del z["in/0"]
    np.savez(tmp_path / "bad.npz", **z)
    with pytest.raises(SystemExit, match="in leaf 0: saved None"):
        det_stages.main(["check", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "x.md")])
    with pytest.raises(SystemExit, match=r"unknown part\(s\) \['joint'\]"):
        det_stages.main(["check", str(saved), "--parts", "joint", "--out", str(tmp_path / "x.md")])
    with pytest.raises(SystemExit, match=r"part\(s\) \['joints pass'\] not in"):
        det_stages.main(["check", str(saved), "--parts", "joints pass", "--out", str(tmp_path / "x.md")])
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(SystemExit, match="not a det_stages file"):
        det_stages.main(["check", str(tmp_path / "junk.npz"), "--out", str(tmp_path / "x.md")])
    assert not (tmp_path / "x.md").exists()


def test_distance_treats_nan_as_equal_and_counts_discrete_mismatches():
    want = {"v": np.array([[0.0, np.nan], [1.0, 2.0]], np.float32), "on": np.array([[True], [False]])}
    got = {"v": np.array([[0.0, np.nan], [1.0, np.nan]], np.float32), "on": np.array([[True], [True]])}
    worst, per, mism = det_stages.distance(got, want)
    assert worst == np.inf and per.tolist() == [0.0, np.inf] and mism == 1
    assert det_stages.distance(want, want)[0] == 0.0
