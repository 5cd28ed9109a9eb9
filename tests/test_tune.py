"""gpulf.tune: SURE, slope range and automatic tuning, checked against the clean light field."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from gpulf import design, noise, reference, simulate, tune
from gpulf.errors import ParameterError, ParameterTypeError

from ._data import data_folder
from ._scenes import THREE_PLANES

SCENE = THREE_PLANES
SIGMA = 0.1
#: the reduced-spectrum engine alone: exact for the circular filter, no refinement
CIRCULAR = {"boundary": "circular"}


@pytest.fixture(scope="module")
def rendered():
    return simulate.render(SCENE)


@pytest.fixture(scope="module")
def clean(rendered) -> np.ndarray:
    return rendered.clean.astype(np.float64)


def _noisy(clean, sigma, seed):
    return (clean + sigma * np.random.default_rng(seed).standard_normal(clean.shape)).astype(np.float32)


def _true_mse(y, H, clean) -> float:
    out = reference.filter_fft(y, H, clamp=False, precision="double")
    return float(((out - clean) ** 2).mean())


def _psnr(mse: float) -> float:
    return 10 * math.log10(1 / mse)


PASSBANDS = {
    "hyperfan": lambda s: design.hyperfan(s, 0.0, 1.4, 0.04),
    "hyperfan-wide": lambda s: design.hyperfan(s, 0.5, 0.5, 0.3, hypercone_bw=0.05),
    "plane": lambda s: design.plane(s, 0.7, 0.06),
    "dualfan": lambda s: design.dualfan(s, 0.0, 1.4, 0.08),
    "hypercone": lambda s: design.hypercone(s, 0.05),
    "gaussian": lambda s: design.gaussian(s, 0.15),
}


@pytest.mark.parametrize("name", sorted(PASSBANDS))
def test_sure_is_unbiased_and_accurate_per_draw(clean, name):
    H = PASSBANDS[name](clean.shape)
    diff, rel = [], []
    for seed in range(8):
        y = _noisy(clean, SIGMA, seed)
        true = _true_mse(y, H, clean)
        est = tune.sure(y, H, SIGMA)
        diff.append(est - true)
        rel.append(est / true - 1)
    diff = np.array(diff)
    # unbiased: the mean difference is within 3 standard errors of 0
    assert abs(diff.mean()) <= 3 * diff.std(ddof=1) / math.sqrt(diff.size) + 1e-7
    assert np.max(np.abs(rel)) < 0.05


def test_sure_with_poisson_gaussian_mean_variance(clean):
    """Independent signal-dependent noise: SURE with the mean variance a mean(y) + b."""
    a, b = 0.02, 0.0025
    H = PASSBANDS["hyperfan-wide"](clean.shape)
    diff = []
    for seed in range(8):
        rng = np.random.default_rng(seed)
        y = (a * rng.poisson(clean / a) + math.sqrt(b) * rng.standard_normal(clean.shape)).astype(np.float32)
        true = _true_mse(y, H, clean)
        est = tune.sure(y, H, math.sqrt(a * float(y.mean()) + b))
        assert abs(est / true - 1) < 0.05
        diff.append(est - true)
    diff = np.array(diff)
    assert abs(diff.mean()) <= 3 * diff.std(ddof=1) / math.sqrt(diff.size) + 1e-7


@pytest.mark.parametrize("family", sorted(tune.FAMILIES))
def test_predictions_match_the_filter_that_is_applied(clean, family):
    """The reduced-spectrum engine (factors, fold, DC, hypercone rescaling) is exact."""
    y = _noisy(clean, SIGMA, 1)
    orc = tune.oracle(y, clean, family, search="fast", starts=1, max_evaluations=60, **CIRCULAR)
    H = orc.passband(y.shape)
    assert orc.predicted_mse == pytest.approx(_true_mse(y, H, clean), rel=1e-4)
    res = tune.auto(y, family, sigma=SIGMA, starts=1, max_evaluations=60, **CIRCULAR)
    H = res.passband(y.shape)
    assert res.predicted_mse == pytest.approx(tune.sure(y, H, SIGMA), rel=1e-4)
    assert res.predicted_mse == pytest.approx(_true_mse(y, H, clean), rel=0.10)
    assert res.passband.kind == family and set(res.params) <= set(tune.FAMILIES[family]) | {"spatial_bw"}
    assert set(tune.FAMILIES[family]) <= set(res.params)
    assert res.evaluations > 0 and res.time_s > 0
    json.dumps(res.to_dict())


def test_odd_and_even_sizes_rgb():
    """Odd/even axis lengths exercise the rfft multiplicities and the (t, v) fold."""
    rng = np.random.default_rng(4)
    base = np.stack([simulate.plane_lf((5, 7, 12, 11), 0.6, seed=k) for k in range(3)], axis=-1)
    y = (base + 0.1 * rng.standard_normal(base.shape)).astype(np.float32)
    for family in ("hyperfan", "plane", "gaussian"):
        orc = tune.oracle(y, base, family, search="fast", starts=1, max_evaluations=40, **CIRCULAR)
        assert orc.predicted_mse == pytest.approx(_true_mse(y, orc.passband(y.shape), base), rel=1e-4)
    res = tune.auto(y, "hyperfan", sigma=[0.1, 0.1, 0.1], starts=1, max_evaluations=40, **CIRCULAR)
    assert res.predicted_mse == pytest.approx(tune.sure(y, res.passband(y.shape), 0.1), rel=1e-4)


def test_factors_equal_the_design_builders():
    shape = (5, 7, 12, 11)
    y = np.zeros(shape + (1,), np.float32)
    obj = tune._sure_objective(y, np.array([0.01]), "rotated", 0.3)
    cases = [("dualfan", (-0.3, 1.2, 0.05), design.dualfan), ("plane", (0.8, 0.07), design.plane),
             ("gaussian", (0.12,), design.gaussian)]
    for kind, params, build in cases:
        full = obj.cut4(build(shape, *params, precision="double"))
        outer = np.outer(obj.factor(kind, params, "tv"), obj.factor(kind, params, "su"))
        np.testing.assert_allclose(outer, full, atol=1e-9)
        # with the spatial band: each factor takes its axis' share
        full = obj.cut4(build(shape, *params, precision="double", spatial_bw=0.15))
        outer = np.outer(obj.factor(kind, params, "tv", 0.15), obj.factor(kind, params, "su", 0.15))
        np.testing.assert_allclose(outer, full, atol=1e-9)
    band = obj.cut4(design.hypercone(shape, 0.2, precision="double", spatial_bw=0.1)
                    / design.hypercone(shape, 0.2, precision="double"))
    np.testing.assert_allclose(np.outer(obj.factor(None, (), "tv", 0.1), obj.factor(None, (), "su", 0.1)), band,
                               atol=1e-9)
    for bw in (0.004, 0.01, 0.05, 0.2):  # rescaled from one single-precision build
        _, qb = obj.hypercone(bw, exact=True)
        hc = obj.cut4(design.hypercone(shape, bw, precision="double"))
        scale = np.abs(obj.B).max()
        np.testing.assert_allclose(qb / scale, obj.B * hc / scale, atol=5e-4)


def test_auto_within_half_db_of_oracle(clean):
    y = _noisy(clean, 0.2, 9)  # input PSNR 14 dB
    res = tune.auto(y, **CIRCULAR)  # sigma and slopes estimated
    orc = tune.oracle(y, clean, **CIRCULAR)
    true = _true_mse(y, res.passband(y.shape), clean)
    assert _psnr(true) > _psnr(orc.predicted_mse) - 0.5
    assert _psnr(true) > 14 + 6  # it does denoise
    assert res.sigma[0] == pytest.approx(0.2, rel=0.03)
    assert res.noise is not None and res.slopes is not None
    assert res.predicted_psnr == pytest.approx(_psnr(res.predicted_mse))


def test_multimodal_surface_finds_the_best_basin():
    """A tilted plane: planar focus has one basin per slope it can favour."""
    r = simulate.render({"geometry": {"views": [9, 9], "size": [64, 64]}, "layers": [
        {"type": "tilted", "slope_range": [-0.5, 1.5], "seed": 21, "cutoff": 0.3}]})
    clean = r.clean.astype(np.float64)
    y = _noisy(clean, 0.2, 1001)
    for family in ("plane", "dualfan"):
        res = tune.auto(y, family, **CIRCULAR)
        orc = tune.oracle(y, clean, family, **CIRCULAR)
        assert _psnr(_true_mse(y, res.passband(y.shape), clean)) > _psnr(orc.predicted_mse) - 0.5


def test_estimate_sigma(clean):
    y = _noisy(clean, 0.15, 2)
    assert tune.estimate_sigma(y) == pytest.approx(0.15, rel=0.03)


def _true_range(r):
    c = r.slopes[(r.slopes.shape[0] - 1) // 2, (r.slopes.shape[1] - 1) // 2]
    return float(np.nanmin(c)), float(np.nanmax(c))


SLOPE_SCENES = {
    "layers": SCENE,
    "two planes": {"geometry": {"views": [9, 9], "size": [64, 64]}, "layers": [
        {"type": "plane", "slope": 2.0, "seed": 1},
        {"type": "plane", "slope": -1.0, "seed": 2, "extent": {"shape": "rect", "center": [32, 32], "size": [40, 40]}},
    ]},
    "tilted": {"geometry": {"views": [9, 9], "size": [64, 64]}, "layers": [
        {"type": "tilted", "slope_range": [0.0, 1.0], "seed": 21}]},
}


@pytest.mark.parametrize("name", sorted(SLOPE_SCENES))
def test_slope_range_covers_the_true_range(name):
    r = simulate.render(SLOPE_SCENES[name])
    lo, hi = _true_range(r)
    y = _noisy(r.clean.astype(np.float64), SIGMA, 3)
    est = tune.estimate_slopes(y, sigma=SIGMA)
    assert est.slope1 <= lo + 0.2 and est.slope2 >= hi - 0.2
    assert est.slope1 >= lo - 0.7 and est.slope2 <= hi + 0.7
    assert est.confidence > 0.5
    assert est.histogram.sum() == pytest.approx(1.0)
    assert est.interval(1.0)[0] <= est.slope1 <= est.slope2 <= est.interval(1.0)[1]


def test_pure_noise_has_low_slope_confidence():
    y = 0.5 + 0.1 * np.random.default_rng(0).standard_normal((9, 9, 48, 48))
    assert tune.estimate_slopes(y.astype(np.float32), sigma=0.1).confidence < 0.2


def test_hci_slopes_match_ground_truth_with_gpulf_sign():
    from gpulf import io

    lf = io.read_hci(data_folder("hci-antinous"))
    crop = (slice(None), slice(None), slice(192, 320), slice(192, 320))
    est = tune.estimate_slopes(lf.data[crop])
    gt = lf.meta["slopes"][crop[2:]]  # = -disparity
    q05, q95 = np.quantile(gt, [0.05, 0.95])
    assert abs(est.slope1 - q05) < 0.3 and abs(est.slope2 - q95) < 0.3
    # the opposite sign convention would not fit
    assert abs(est.slope1 + q95) + abs(est.slope2 + q05) > 1.0


def test_bad_inputs_name_the_parameter(clean):
    y = clean.astype(np.float32)
    with pytest.raises(ParameterError, match="family"):
        tune.auto(y, "wiener", sigma=0.1)
    with pytest.raises(ParameterError, match="sigma"):
        tune.auto(y, sigma=-0.1)
    with pytest.raises(ParameterError, match="sigma"):
        tune.auto(y, sigma=[0.1, 0.2])
    with pytest.raises(ParameterError, match="bw_range"):
        tune.auto(y, sigma=0.1, bw_range=(0.3, 0.1))
    with pytest.raises(ParameterError, match="slopes"):
        tune.auto(y, sigma=0.1, slopes=(1.0, -1.0))
    with pytest.raises(ParameterError, match="search"):
        tune.auto(y, sigma=0.1, search="random")
    with pytest.raises(ParameterError, match="noise_model"):
        tune.auto(y, noise_model="laplace")
    with pytest.raises(ParameterError, match="starts"):
        tune.auto(y, sigma=0.1, starts=0)
    with pytest.raises(ParameterError, match="views"):
        tune.auto(y[:2, :2], sigma=0.1)
    with pytest.raises(ParameterError, match="clean"):
        tune.oracle(y, clean[:, :, :32])
    with pytest.raises(ParameterError, match="H"):
        tune.sure(y, np.ones((9, 9, 32, 32)), 0.1)
    with pytest.raises(ParameterError, match="coverage"):
        tune.estimate_slopes(y, sigma=0.1, coverage=0)
    with pytest.raises(ParameterTypeError, match="spectrum"):
        tune.estimate_slopes(y, spectrum="x")
    with pytest.raises(ParameterError, match="channel"):
        tune.auto(y, sigma=noise.NoiseModel("gaussian", (0.1, 0.1)))


def test_fixed_parameters_are_held_and_the_rest_tuned():
    from gpulf import simulate

    r = simulate.render(simulate.load_scene("demo"))
    res = tune.auto(r.observed, "hyperfan", fixed={"slope1": 0.0, "slope2": 1.4}, spatial=False, **CIRCULAR)
    assert res.params["slope1"] == 0.0 and res.params["slope2"] == 1.4
    # the bandwidths are the SURE optimum given those slopes: no better one on a small grid
    from gpulf import reference

    def true_mse(bw, hbw):
        pb = design.passband("hyperfan", slope1=0.0, slope2=1.4, bw=bw, hypercone_bw=hbw)
        y = reference.filter_fft(r.observed, pb(r.observed.shape), clamp=False)
        return float(np.mean((y.astype(np.float64) - r.clean) ** 2))

    best = true_mse(res.params["bw"], res.params["hypercone_bw"])
    for f in (0.7, 1.4):
        assert best <= 1.02 * true_mse(res.params["bw"] * f, res.params["hypercone_bw"])
        assert best <= 1.02 * true_mse(res.params["bw"], res.params["hypercone_bw"] * f)
    with pytest.raises(ParameterTypeError, match="slope3"):
        tune.auto(r.observed, "hyperfan", fixed={"slope3": 0})
    with pytest.raises(ParameterError, match="nothing left"):
        tune.auto(r.observed, "plane", fixed={"slope": 0, "bw": 0.1})


# --------------------------------------------------------------------------- the applied filter

SMALL = {"geometry": {"views": [5, 5], "size": [32, 32]}, "layers": [
    {"type": "plane", "slope": 0.8, "seed": 31, "mean": 0.5, "contrast": 0.2},
    {"type": "plane", "slope": 0.2, "seed": 32, "mean": 0.45, "contrast": 0.2,
     "extent": {"shape": "disc", "center": [16, 16], "radius": 9}}]}


@pytest.fixture(scope="module")
def small():
    return simulate.render(SMALL).clean.astype(np.float64)


def _applied_mse(y, pb, clean, boundary=None) -> float:
    import gpulf

    out = gpulf.filter(y, pb, method="frequency", boundary=boundary, clamp=False, precision="double")
    return float(((out - clean) ** 2).mean())


@pytest.mark.parametrize("boundary", ["slope", "zero"])
def test_sure_of_the_applied_filter_is_unbiased(small, boundary):
    """SURE with the filter's true diagonal (folded self weights over the filtered weight)
    against the true error of gpulf.filter, over noise draws (a small light field: one draw's
    estimate spreads by up to about 20 %)."""
    pb = design.passband("hyperfan", slope1=0.1, slope2=0.9, bw=0.08, hypercone_bw=0.06, spatial_bw=0.25)
    diff = []
    for seed in range(6):
        y = _noisy(small, SIGMA, 100 + seed)
        true = _applied_mse(y, pb, small, boundary)
        est = tune.sure_applied(y, pb, SIGMA, boundary)
        assert abs(est / true - 1) < 0.3
        diff.append(est - true)
    diff = np.array(diff)
    assert abs(diff.mean()) <= 3 * diff.std(ddof=1) / math.sqrt(diff.size) + 1e-7


def test_auto_predicts_the_filter_it_tunes_for(small):
    y = _noisy(small, 0.15, 7)
    res = tune.auto(y, "hyperfan", sigma=0.15, slopes=(0.1, 0.9), refine_evaluations=6)
    assert res.boundary == "default" and "refine" in res.timings
    assert res.predicted_mse == pytest.approx(tune.sure_applied(y, res.passband, 0.15), rel=1e-4)
    assert res.predicted_mse == pytest.approx(_applied_mse(y, res.passband, small), rel=0.3)  # one draw
    orc = tune.oracle(y, small, "hyperfan", slopes=(0.1, 0.9), search="fast", refine_evaluations=6)
    assert orc.predicted_mse == pytest.approx(_applied_mse(y, orc.passband, small), rel=1e-3)
    assert _psnr(_applied_mse(y, res.passband, small)) > _psnr(orc.predicted_mse) - 0.5


def test_slopes_stay_within_the_estimated_range_and_fans_are_not_planes(small):
    y = _noisy(small, 0.2, 8)
    for family in ("hyperfan", "dualfan", "plane"):
        res = tune.auto(y, family, sigma=0.2, slopes=(0.2, 0.8), **CIRCULAR)
        lo, hi = res.passband.slopes
        margin = max(tune.SLOPE_MARGIN[0] * 0.6, tune.SLOPE_MARGIN[1])
        assert 0.2 - margin - 1e-9 <= lo <= hi <= 0.8 + margin + 1e-9, (family, lo, hi)
        if family != "plane":
            assert hi - lo >= tune.MIN_FAN - 1e-9, (family, lo, hi)
    # a single plane: the fan wants to collapse; allowed only when asked
    one = simulate.plane_lf((5, 5, 32, 32, 1), 0.5, seed=4).astype(np.float64)
    y = _noisy(one, 0.2, 9)
    res = tune.auto(y, "dualfan", sigma=0.2, slopes=(0.3, 0.7), **CIRCULAR)
    assert res.params["slope2"] - res.params["slope1"] >= tune.MIN_FAN - 1e-9
    loose = tune.auto(y, "dualfan", sigma=0.2, slopes=(0.3, 0.7), allow_degenerate=True, **CIRCULAR)
    assert loose.predicted_mse <= res.predicted_mse * (1 + 1e-6)


def test_bandwidth_floor_and_bounds_are_reported(small):
    assert tune.bandwidth_floor((9, 9)) == pytest.approx(0.5 / 17)
    assert tune.bandwidth_floor((5, 10)) == pytest.approx(0.5 / 19)
    y = _noisy(small, 0.1, 10)
    res = tune.auto(y, "gaussian", sigma=0.1, spatial=False, **CIRCULAR)
    assert res.params["bw"] >= tune.bandwidth_floor((5, 5)) - 1e-12
    # a range whose top is far too narrow for this scene: the search ends on it, and says so
    tight = tune.auto(y, "gaussian", sigma=0.1, spatial=False, bw_range=(0.01, 0.02), **CIRCULAR)
    assert tight.params["bw"] == pytest.approx(0.02, rel=1e-2)
    assert tight.on_bound == {"bw": "upper 0.02"}
    assert json.loads(json.dumps(tight.to_dict()))["on_bound"] == {"bw": "upper 0.02"}


def test_parameters_are_rounded_for_reports(small):
    y = _noisy(small, 0.2, 11)
    res = tune.auto(y, "hyperfan", sigma=0.2, **CIRCULAR)
    for k, v in res.params.items():
        if "slope" in k:
            assert round(v, 3) == v
        else:
            assert float(f"{v:.3g}") == v
    assert res.passband.params["slope1"] == res.params["slope1"]


def test_spatial_band_is_tuned_and_helps_a_smooth_scene():
    """A smooth texture in heavy noise: the hyperfan passes every spatial frequency along its
    fan, so a spatial band lowers the error; SURE finds it and scores it exactly."""
    clean = simulate.plane_lf((5, 5, 48, 48, 1), 0.4, seed=5, cutoff=0.08).astype(np.float64)
    y = _noisy(clean, 0.2, 12)
    with_band = tune.auto(y, "hyperfan", sigma=0.2, slopes=(0.2, 0.6), **CIRCULAR)
    without = tune.auto(y, "hyperfan", sigma=0.2, slopes=(0.2, 0.6), spatial=False, **CIRCULAR)
    assert "spatial_bw" in with_band.params and with_band.params["spatial_bw"] < tune.SPATIAL_RANGE[1]
    assert _true_mse(y, with_band.passband(y.shape), clean) < 0.8 * _true_mse(y, without.passband(y.shape), clean)
    assert with_band.predicted_mse == pytest.approx(tune.sure(y, with_band.passband(y.shape), 0.2), rel=1e-4)


def _bowl(space, target, scale):
    """An analytic objective: a quadratic bowl at ``target`` (internal coordinates)."""
    def score(qs):
        return np.array([float((((np.asarray(q) - target) / scale) ** 2).sum()) for q in qs])
    return score


def test_pattern_search_travels_to_a_far_optimum_within_the_refine_budget():
    space = tune._space("hyperfan", (0.2, 0.75), (0.002, 0.32), 4.0, (0.02, 0.64), tune.MIN_FAN)
    # the applied optimum of a Lytro capture lay this far from the reduced spectrum's
    start = np.array([0.24, 0.40, math.log(0.13), math.log(0.058), math.log(0.23)])
    target = np.array([0.52, 0.63, math.log(0.032), math.log(0.049), math.log(0.27)])
    scale = np.array([0.05, 0.05, 0.3, 0.3, 0.3])
    score = _bowl(space, target, scale)
    f0 = float(score([start])[0])
    q, f = tune._pattern(tune._guarded(space, score), space, start, f0, 24)
    qc, fc = tune._compass(tune._guarded(space, score), _half_steps(space), start, f0, 24)
    assert f < 0.05 * f0  # most of the way, in 24 evaluations
    assert f < fc  # the compass at half steps (the refinement before) ends farther
    np.testing.assert_allclose(q[:2], target[:2], atol=0.06)


def test_pattern_search_keeps_a_fan_at_least_min_fan_wide():
    space = tune._space("hyperfan", (0.0, 0.5), (0.002, 0.32), 4.0, None, tune.MIN_FAN)
    target = np.array([0.3, 0.3, math.log(0.05), math.log(0.05)])  # a plane: narrower than a fan may be
    score = tune._guarded(space, _bowl(space, target, np.array([0.05, 0.05, 0.3, 0.3])))
    start = np.array([0.0, 0.5, math.log(0.1), math.log(0.1)])
    q, f = tune._pattern(score, space, start, float(score([start])[0]), 60)
    assert math.isfinite(f) and space.valid(q)
    assert q[1] - q[0] >= tune.MIN_FAN - 1e-9
    assert abs((q[0] + q[1]) / 2 - 0.3) < 0.03  # centred on the plane


def _half_steps(space):
    from dataclasses import replace

    return replace(space, steps=space.steps / 2)


def test_pattern_search_returns_the_best_point_it_evaluated():
    """Whatever evaluation the budget ends on (in an exploration, after a pattern move), the
    result is the best candidate scored: the minimum over a record of every evaluation."""
    space = tune._space("hyperfan", (0.2, 0.75), (0.002, 0.32), 4.0, (0.02, 0.64), tune.MIN_FAN)
    start = np.array([0.24, 0.40, math.log(0.13), math.log(0.058), math.log(0.23)])
    target = np.array([0.52, 0.63, math.log(0.032), math.log(0.049), math.log(0.27)])
    bowl = _bowl(space, target, np.array([0.05, 0.05, 0.3, 0.3, 0.3]))
    for budget in range(1, 40):
        seen = []

        def score(qs):
            vals = bowl(qs)
            seen.extend(zip(vals, (np.array(q) for q in qs)))
            return vals

        f0 = float(bowl([start])[0])
        q, f = tune._pattern(score, space, start, f0, budget)
        assert len(seen) <= budget
        best = min([f0] + [v for v, _ in seen])
        assert f == best, budget
        assert float(bowl([q])[0]) == f
