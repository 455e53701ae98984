"""experiments/scatter_repro.py: the loop's semantics, and a right and a wrong scatter told apart."""
import numpy as np

from experiments import scatter_repro as sr


def test_loop_semantics_and_the_table_tell_a_wrong_scatter():
    x, idx, u = np.zeros((1, 3), np.float32), np.array([[0, 0, 3, -1]]), np.array([[1, 2, 4, 8]], np.float32)
    np.testing.assert_array_equal(sr.reference(x, idx, u), [[3, 0, 8]])  # repeats add, past the end dropped
    rng = np.random.default_rng(0)
    past = sr.index_rows("repeated, some past the end", rng)
    assert past.shape == (sr.ENVS, sr.UPDATES) and (past >= sr.BODIES).any()
    assert sorted(sr.index_rows("unique, in range", rng)[5]) == list(range(sr.BODIES))
    for kind in sr.KINDS:
        for form in sr.FORMS:
            err, bad = sr.cell(kind, form)
            assert err < 1e-5 and bad == 0, (kind, form, err)
    err, bad = sr.cell("repeated, in range", "scalars (envs, bodies)", op=lambda x, i, u: x.at[i].set(u))
    assert err > 0.1 and bad > sr.ENVS // 2
    text = sr.table()
    assert text.count("\n| ") == len(sr.KINDS) + 1 and "| unique, in range | 0 (0/64) |" in text


def test_collision_model_marks_the_env_after_an_index_past_the_end():
    # env 0 updates body 2 and (past the end of 3 bodies) 3 + 1; env 1 updates body 1: hit; env 2 body 0: not
    idx = np.array([[2, 4], [1, 1], [0, -1]])
    assert sr.collided_envs(idx, bodies=3) == [1]
    assert sr.collided_envs(np.array([[5, 0], [2, 2]]), bodies=3) == [1]  # 5 = 3 + 2 lands on env 1's body 2
    assert "| repeated, in range | 0/64 |" in sr.predicted()
    # jax2d's row: all but env 0 by the model, which ignores that its updates past the end are 0 (GPU: 1/64)
    assert f"| {sr.ZERO_PAST_END} | 63/64 |" in sr.predicted()
