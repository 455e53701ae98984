"""experiments/env_scaling.py: the sweep's calls and their projected time, on hand-counted presets."""
import pytest

from acnet_jax.kinetix import get_preset
from experiments import env_scaling as es


def test_projection_sums_each_calls_steps_over_the_rate_at_its_batch():
    # 2 levels x 64 steps; naive's d = 0, 1 in one call of 2 x 16 envs, BID's in one of 2 x 4
    kp = get_preset("tiny", ("schemes=naive,bid", "max_delay_batch=2", "eval_envs=16", "bid_eval_envs=4"))
    assert es.call_shapes(kp) == [(32, 2 * 32 * 64), (8, 2 * 8 * 64)]
    got = es.projection(kp, {32: 1024.0, 8: 256.0})
    assert got["headline"] == got["grid"] == {"calls": 2, "env_steps": 5120, "seconds": 8.0}
    assert es.scheme_steps(kp) == {"naive": 4096, "bid": 1024}
    assert es.scheme_envs(kp) == {"naive": 2 * 32, "bid": 2 * 8}  # the plot's x: envs of both levels at once
    # one cell per call: twice the calls, the same steps, each at the smaller batch's rate
    one = es.projection(get_preset("tiny", ("schemes=naive,bid", "max_delay_batch=1", "eval_envs=16",
                                            "bid_eval_envs=4")), {16: 512.0, 4: 128.0})
    assert one["grid"] == {"calls": 4, "env_steps": 5120, "seconds": 16.0}
    with pytest.raises(ValueError, match=r"no rate measured at \[8\] envs per level"):
        es.projection(kp, {32: 1.0})


def test_the_full_grid_counts_every_e_and_main_refuses_sizes_short_of_the_sweeps():
    kp = get_preset("tiny", ("schemes=naive", "grid=full", "max_delay_batch=1", "eval_envs=16"))
    # d = 0: e = 1..8, d = 1: e = 1..7 (d + e <= H = 8); each cell 2 levels x 16 envs x ceil(64 / e) * e steps
    cells = [e for e in range(1, 9)] + [e for e in range(1, 8)]
    assert es.call_shapes(kp) == [(16, 2 * 16 * -(-64 // e) * e) for e in sorted(cells)]
    assert es.projection(kp, {16: 1.0})["headline"]["calls"] == 2
    with pytest.raises(ValueError, match=r"lacks the sweep's batches \[1536, 2048, 4096, 6144, 8192\]"):
        es.main(["--sizes", "512,1024"])
    with pytest.raises(ValueError, match=r"--plot 'p.png' has nothing to draw"):
        es.main(["--sizes", "0", "--plot", "p.png"])


def _report(delay: int, rates: dict[str, int], **knobs) -> str:
    """A `--sweep-s` report as main writes it (es.report), of the tiny preset sweeping these schemes."""
    kp = get_preset("tiny", (f"schemes={','.join(rates)}", "eval_envs=16", "bid_eval_envs=4",
                             *(f"{k}={v}" for k, v in knobs.items())))
    timing = {"calls": len(rates), "run_s": 1.0, "compile_s": 1.0, "env_steps": 1,
              "per_scheme": {s: {"env_steps_per_s": float(r)} for s, r in rates.items()}}
    return es.report(kp, {}, 64, "cpu", "python -m experiments.env_scaling", timing, 9.0, (delay,))


def test_bounds_price_e1_calls_at_e1_rates_and_the_rest_between_e4_and_e1(tmp_path, capsys):
    # 2 levels x 64 steps, one cell per call: d = 0 at e = 1..8, d = 1 at e = 1..7; each 2 x 16 x ceil(64/e)e
    kp = get_preset("tiny", ("schemes=training_rtc", "grid=full", "max_delay_batch=1", "eval_envs=16",
                             "bid_eval_envs=4"))
    steps = {e: 2 * 16 * -(-64 // e) * e for e in range(1, 9)}
    e1 = 2 * steps[1]  # the headline: d = 0 and d = 1 both at e = 1
    rest = sum(steps[e] for e in range(2, 9)) + sum(steps[e] for e in range(2, 8))
    texts = [_report(1, {"training_rtc": 100}), _report(4, {"naive": 400, "rtc": 7})]
    got = es.bounds(kp, texts)
    assert got["headline"] == (pytest.approx(e1 / 100), pytest.approx(e1 / 100))
    assert got["grid"] == (pytest.approx(e1 / 100 + rest / 400), pytest.approx((e1 + rest) / 100))
    # the CLI prints minutes from the report files and needs no device work
    for i, t in enumerate(texts):
        (tmp_path / f"r{i}.md").write_text(t)
    es.main(["--preset", "tiny", "--set", "schemes=training_rtc", "grid=full", "max_delay_batch=1", "eval_envs=16",
             "bid_eval_envs=4", "--bounds", str(tmp_path / "r0.md"), str(tmp_path / "r1.md")])
    lo, hi = got["grid"]
    assert capsys.readouterr().out.splitlines()[0] == f"grid: {lo / 60:.1f} - {hi / 60:.1f} min"
    # without --set's episode counts it prices the reports' (16, BID 4), not the issue's 2048 (BID 512)
    es.main(["--preset", "tiny", "--set", "schemes=training_rtc", "grid=full", "max_delay_batch=1", "--bounds",
             str(tmp_path / "r0.md"), str(tmp_path / "r1.md")])
    assert capsys.readouterr().out.splitlines()[0] == f"grid: {lo / 60:.1f} - {hi / 60:.1f} min"
    with pytest.raises(ValueError, match=r"swept \{'eval_envs': 16, 'bid_eval_envs': 4\}, not this preset's "
                                         r"eval_envs=2048, bid_eval_envs=4$"):  # a count --set names must match
        es.main(["--preset", "tiny", "--set", "schemes=training_rtc", "eval_envs=2048", "--bounds",
                 str(tmp_path / "r0.md"), str(tmp_path / "r1.md")])
    with pytest.raises(ValueError, match="no rate measured for naive at e = 4"):
        es.bounds(kp, texts[:1])
    with pytest.raises(ValueError, match=r"swept \{'eval_envs': 2048, 'bid_eval_envs': 4\}, not this preset's"):
        es.bounds(kp, [_report(1, {"training_rtc": 100}, eval_envs=2048)] + texts[1:])
    with pytest.raises(ValueError, match="--bounds reads reports only: drop --sweep-s, --out"):
        es.main(["--bounds", str(tmp_path / "r0.md"), "--sweep-s", "5", "--out", "x.md"])
    with pytest.raises(ValueError, match="a report at delay 2"):
        es.bounds(kp, [_report(2, {"naive": 1})])
    with pytest.raises(ValueError, match="not a report of `env_scaling --sweep-s`"):
        es.bounds(kp, ["# something else\n"])
