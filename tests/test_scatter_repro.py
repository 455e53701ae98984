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
