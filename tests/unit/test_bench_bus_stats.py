"""The statistics `hil bench bus` reports: Otsu's threshold, the latency modes,
the ratios within each mode and the verdict."""
import numpy as np
import pytest

from benchmarks import bench_bus as bb


def _bimodal(rng, n, fast_us, slow_us, share, spread=0.08):
    k = int(n * share)
    a = np.concatenate([rng.lognormal(np.log(fast_us), spread, k), rng.lognormal(np.log(slow_us), spread, n - k)])
    rng.shuffle(a)
    return list(a * 1e-6)


def test_otsu_splits_two_modes_between_them():
    rng = np.random.default_rng(1)
    x = np.log(np.asarray(_bimodal(rng, 4000, 45.0, 230.0, 0.7)))
    cut_us = np.exp(bb.otsu_threshold(x)) * 1e6
    assert 60.0 < cut_us < 180.0


def test_modes_found_with_each_paths_share_and_medians():
    rng = np.random.default_rng(2)
    paths = {"raw_loop": _bimodal(rng, 2000, 45.0, 230.0, 0.8),
             "runtime": _bimodal(rng, 2000, 54.0, 250.0, 0.45)}
    m = bb.latency_modes(paths)
    assert m is not None
    assert m["raw_loop"]["fast_share"] == pytest.approx(0.8, abs=0.02)
    assert m["runtime"]["fast_share"] == pytest.approx(0.45, abs=0.02)
    assert m["raw_loop"]["fast_p50_us"] == pytest.approx(45.0, rel=0.03)
    assert m["runtime"]["slow_p50_us"] == pytest.approx(250.0, rel=0.03)
    c = bb.compare(paths, "runtime", "raw_loop", 50, m)
    assert c["fast_mode"]["ratio"] == pytest.approx(54.0 / 45.0, rel=0.04)
    assert c["slow_mode"]["ratio"] == pytest.approx(250.0 / 230.0, rel=0.04)
    # the pooled p50s sit in different modes here: their ratio says nothing of the runtime
    assert c["p50"] > 1.5


def test_unimodal_latency_has_no_modes():
    rng = np.random.default_rng(3)
    paths = {"raw_loop": list(rng.lognormal(np.log(21e-6), 0.1, 2000)),
             "runtime": list(rng.lognormal(np.log(28e-6), 0.1, 2000))}
    assert bb.latency_modes(paths) is None
    c = bb.compare(paths, "runtime", "raw_loop", 50, None)
    assert c["p50"] == pytest.approx(28.0 / 21.0, rel=0.03)
    assert c["paired"]["blocks"] == 40


def test_verdict_takes_the_worst_mode():
    rng = np.random.default_rng(4)
    ok = {"raw_loop": _bimodal(rng, 2000, 45.0, 230.0, 0.7), "runtime": _bimodal(rng, 2000, 50.0, 240.0, 0.7)}
    bad = {"raw_loop": _bimodal(rng, 2000, 45.0, 230.0, 0.7), "runtime": _bimodal(rng, 2000, 60.0, 240.0, 0.7)}
    for paths, word in ((ok, "met"), (bad, "NOT met")):
        modes = bb.latency_modes(paths)
        r = {"state": {"modes": modes, "vs_raw_loop": bb.compare(paths, "runtime", "raw_loop", 50, modes)}}
        assert bb.verdict(r, "state").startswith(word + " ")


def test_cpu_plan_rejects_an_unknown_choice():
    with pytest.raises(ValueError, match="--cpus 'both'"):
        bb.cpu_plan("both")
    tx, rx = bb.cpu_plan("same")
    assert tx == rx and len(tx) == 1


def test_a_few_outliers_are_not_a_mode_of_a_path():
    rng = np.random.default_rng(5)
    raw = _bimodal(rng, 2000, 45.0, 230.0, 0.7)
    runtime = list(rng.lognormal(np.log(50.0), 0.08, 1998) * 1e-6) + [900e-6, 950e-6]
    m = bb.latency_modes({"raw_loop": raw, "runtime": runtime})
    assert m is not None and m["runtime"]["slow_p50_us"] is None and m["raw_loop"]["slow_p50_us"] is not None
    c = bb.compare({"raw_loop": raw, "runtime": runtime}, "runtime", "raw_loop", 50, m)
    assert "slow_mode" not in c and c["fast_mode"]["ratio"] == pytest.approx(50.0 / 45.0, rel=0.04)
    r = {"state": {"modes": m, "vs_raw_loop": c}}
    assert bb.verdict(r, "state").startswith("met ")


def test_check_args_names_the_bad_option():
    assert bb.check_args(0, "any") == "bench bus: --n 0: expected at least one sample per path"
    assert "--cpus 'x'" in bb.check_args(10, "x")
    assert bb.check_args(10, "same") is None
