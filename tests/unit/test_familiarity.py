"""Familiarity: the Bayesian Gaussian mixture over S_V (agent/learn/familiarity.py)."""
from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest

from agent.learn.familiarity import CovarianceType, Familiarity, FamiliarityConfig

DIM = 8
CENTRES = np.stack([np.full(DIM, 1.0), np.full(DIM, -1.0)])  # two clusters in 8-D


def cluster_points(rng: np.random.Generator, n: int, spread: float = 0.1) -> np.ndarray:
    """n points (n, DIM), alternating between the two centres, Gaussian noise of std spread."""
    return CENTRES[np.arange(n) % 2] + spread * rng.standard_normal((n, DIM))


def fitted(config: FamiliarityConfig, n_points: int = 256, seed: int = 0) -> Familiarity:
    """A Familiarity fed V points per exploration step until it has fitted at least once."""
    fam = Familiarity(config, DIM)
    rng = np.random.default_rng(seed)
    points = cluster_points(rng, n_points)
    for chunk in np.split(points, n_points // config.samples_per_explore):
        fam.add(chunk)
        fam.step()
    assert fam.ready
    return fam


def test_least_familiar_picks_the_state_far_from_both_clusters():
    fam = fitted(FamiliarityConfig(samples_per_explore=32, min_points=64))
    rng = np.random.default_rng(1)
    candidates = cluster_points(rng, 10)
    candidates[7] = np.array([3.0, -3.0] * (DIM // 2))  # far from both centres
    assert fam.least_familiar(candidates) == 7
    scores = fam.log_likelihood(candidates)
    assert scores.shape == (10,)
    assert scores[7] < np.delete(scores, 7).min() - 10.0
    # a candidate set without the far one: the pick is one of the cluster states, any index
    assert 0 <= fam.least_familiar(np.delete(candidates, 7, axis=0)) < 9


def test_ties_go_to_the_lowest_index():
    fam = fitted(FamiliarityConfig())
    far = np.full((4, DIM), 5.0)
    far[[0, 3]] = 0.0  # rows 1 and 2 are identical and least familiar
    assert fam.least_familiar(far) == 1


def test_refit_schedule():
    config = FamiliarityConfig(samples_per_explore=32, min_points=64, refit_every=3, window=512)
    fam = Familiarity(config, DIM)
    rng = np.random.default_rng(0)
    fit_steps = []
    for step in range(1, 13):
        fam.add(cluster_points(rng, 32))
        elapsed = fam.step()
        assert fam.ready == (step >= 2)
        fitted_now = fam.n_fits > len(fit_steps)
        assert (elapsed is not None) == fitted_now  # a time is returned exactly when it fitted
        if fitted_now:
            assert fam.steps_since_fit == 0 and np.isfinite(elapsed)
            fit_steps.append(step)
    # first fit as soon as the window holds 64 rows (step 2), then every 3 exploration steps
    assert fit_steps == [2, 5, 8, 11]
    assert fam.n_fits == 4 and fam.explore_steps == 12


def test_window_is_bounded_and_keeps_the_newest_rows():
    config = FamiliarityConfig(window=64, min_points=64, samples_per_explore=16)
    fam = Familiarity(config, DIM)
    rng = np.random.default_rng(0)
    added = rng.standard_normal((10 * 64, DIM))
    for chunk in np.split(added, 40):
        fam.add(chunk)
        fam.step()
    assert fam.window.shape == (64, DIM)
    np.testing.assert_array_equal(fam.window, added[-64:])
    fam.add(added)  # one chunk larger than the window
    np.testing.assert_array_equal(fam.window, added[-64:])
    with pytest.raises(ValueError):
        fam.window[0, 0] = 1.0  # read-only view


def _plain_types_only(value) -> bool:
    if isinstance(value, dict):
        return all(isinstance(k, str) and _plain_types_only(v) for k, v in value.items())
    if isinstance(value, list):
        return all(_plain_types_only(v) for v in value)
    return value is None or isinstance(value, (np.ndarray, bool, int, float, str))


@pytest.mark.parametrize("covariance", list(CovarianceType))
@pytest.mark.parametrize("warm_start", [True, False])
def test_state_dict_round_trip_scores_and_refits_identically(covariance, warm_start):
    config = FamiliarityConfig(covariance=covariance, warm_start=warm_start, n_components=3,
                               refit_every=2)
    original = fitted(config, n_points=128)
    state = copy.deepcopy(original.state_dict())
    assert _plain_types_only(state)

    restored = Familiarity(config, DIM)
    restored.load_state_dict(state)
    probe = np.random.default_rng(5).standard_normal((20, DIM))
    np.testing.assert_array_equal(restored.log_likelihood(probe), original.log_likelihood(probe))
    np.testing.assert_array_equal(restored.window, original.window)

    rng = np.random.default_rng(9)
    for _ in range(2):  # the next refit is due on the second step
        chunk = cluster_points(rng, 32, spread=0.3)
        original.add(chunk)
        restored.add(chunk)
        assert (original.step() is None) == (restored.step() is None)
    assert original.n_fits == restored.n_fits == 3
    np.testing.assert_array_equal(restored.log_likelihood(probe), original.log_likelihood(probe))
    np.testing.assert_array_equal(restored._mixture.means_, original._mixture.means_)


def test_state_dict_before_any_fit_and_mismatches():
    config = FamiliarityConfig()
    fam = Familiarity(config, DIM)
    fam.add(np.zeros((10, DIM)))
    fam.step()
    other = Familiarity(config, DIM)
    other.load_state_dict(fam.state_dict())
    assert not other.ready and other.window.shape == (10, DIM) and other.explore_steps == 1

    state = fitted(config).state_dict()
    with pytest.raises(ValueError, match="feature_dim"):
        Familiarity(config, DIM + 1).load_state_dict(state)
    with pytest.raises(ValueError, match="n_components"):
        Familiarity(FamiliarityConfig(n_components=4), DIM).load_state_dict(state)
    with pytest.raises(ValueError, match="covariance"):
        Familiarity(FamiliarityConfig(covariance="full"), DIM).load_state_dict(state)


def test_not_ready_raises():
    fam = Familiarity(FamiliarityConfig(), DIM)
    assert not fam.ready
    fam.add(np.zeros((32, DIM)))
    assert fam.step() is None  # below min_points
    with pytest.raises(RuntimeError):
        fam.least_familiar(np.zeros((3, DIM)))
    with pytest.raises(RuntimeError):
        fam.log_likelihood(np.zeros((3, DIM)))


def test_bad_features_raise():
    fam = fitted(FamiliarityConfig())
    with pytest.raises(ValueError):
        fam.add(np.zeros((4, DIM + 1)))
    with pytest.raises(ValueError):
        fam.add(np.full((4, DIM), np.nan))
    with pytest.raises(ValueError):
        fam.least_familiar(np.zeros((0, DIM)))


@pytest.mark.parametrize("kwargs", [
    {"n_components": 0}, {"covariance": "bogus"}, {"window": 32, "min_points": 64},
    {"min_points": 3, "n_components": 5}, {"min_points": 1, "n_components": 1},
    {"refit_every": 0}, {"samples_per_explore": 0}, {"max_iter": 0}, {"reg_covar": 0.0},
    {"reg_covar": float("nan")}, {"seed": -1}, {"warm_start": 1}, {"window": 2.5}, {"fit_threads": 0},
])
def test_bad_config_raises(kwargs):
    with pytest.raises(ValueError):
        FamiliarityConfig(**kwargs)


def test_config_accepts_strings_and_feature_dim_is_checked():
    assert FamiliarityConfig(covariance="tied").covariance is CovarianceType.TIED
    with pytest.raises(ValueError):
        Familiarity(FamiliarityConfig(), 0)


def test_deterministic_and_convergence_warnings_are_not_spammed():
    config = FamiliarityConfig(max_iter=1, refit_every=1)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a, b = fitted(config), fitted(config)
    assert not [w for w in caught if "converge" in str(w.message)]
    assert a.n_unconverged == a.n_fits > 1
    probe = np.random.default_rng(3).standard_normal((5, DIM))
    np.testing.assert_array_equal(a.log_likelihood(probe), b.log_likelihood(probe))


def test_fit_cost_256_points_256_dims_diag():
    fam = Familiarity(FamiliarityConfig(min_points=256, samples_per_explore=256), 256)
    fam.add(np.random.default_rng(0).random((256, 256)))
    elapsed = fam.step()
    assert elapsed is not None and fam.ready
    print(f"\nBGMM fit, 256 points x 256 dims, diag, K=5: {elapsed:.1f} ms")


@pytest.mark.parametrize("prior", ["dirichlet_process", "dirichlet_distribution"])
@pytest.mark.parametrize("dim,k", [(8, 5), (256, 5), (3, 1)])
def test_diag_scorer_equals_sklearn_score_samples(prior, dim, k):
    """The precomputed diag scorer is sklearn's score_samples, near the data and far from it
    (where the logsumexp over components must not underflow)."""
    from sklearn.mixture import BayesianGaussianMixture

    from agent.learn.familiarity import DiagScorer

    rng = np.random.default_rng(dim + k)
    data = np.concatenate([rng.normal(0.2, 0.05, (150, dim)), rng.normal(0.7, 0.1, (150, dim))])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = BayesianGaussianMixture(n_components=k, covariance_type="diag", reg_covar=1e-4,
                                    weight_concentration_prior_type=prior, random_state=0,
                                    max_iter=50).fit(data)
    x = np.concatenate([data[:5], rng.uniform(0, 1, (5, dim)), np.full((2, dim), 40.0)])
    want = g.score_samples(x)
    got = DiagScorer(g).log_density(x)
    assert np.allclose(got, want, rtol=1e-9, atol=1e-7)
    assert np.argmin(got) == np.argmin(want)


def test_familiarity_scores_through_the_diag_scorer_and_restores_it():
    fam = fitted(FamiliarityConfig())
    x = cluster_points(np.random.default_rng(5), 10, spread=0.5)
    assert np.allclose(fam.log_likelihood(x),
                       fam._mixture.score_samples(fam.mixture_space(x))
                       + fam.transform.extra_log_density(x), rtol=1e-9)
    other = Familiarity(FamiliarityConfig(), DIM)
    other.load_state_dict(fam.state_dict())
    assert np.array_equal(other.log_likelihood(x), fam.log_likelihood(x))


@pytest.mark.parametrize("scaling", ["none", "standardize", "pca"])
def test_every_scaling_restores_exactly(scaling):
    cfg = FamiliarityConfig(scaling=scaling, pca_components=3)
    fam = fitted(cfg)
    x = cluster_points(np.random.default_rng(6), 10, spread=0.5)
    other = Familiarity(cfg, DIM)
    other.load_state_dict(fam.state_dict())
    assert np.array_equal(other.log_likelihood(x), fam.log_likelihood(x))
    assert fam.mixture_space(x).shape == (10, 3 if scaling == "pca" else DIM)


def test_near_constant_pixels_no_longer_decide_familiarity():
    """Images: most pixels are (nearly) constant — sky and ground — and a few carry the
    scene. In the raw space a diagonal mixture gives those constant pixels precisions of
    ~1/reg_covar, so a candidate that is off by a hair there is judged the least familiar,
    however ordinary its informative part. In the scaled space the candidate whose
    informative pixels are unseen is the least familiar one."""
    rng = np.random.default_rng(0)
    n, dim = 512, 64
    window = np.full((n, dim), 0.5)
    window[:, :8] = rng.uniform(0.3, 0.7, (n, 8))  # the informative pixels vary
    window[:, 8:] += rng.normal(0.0, 1e-4, (n, dim - 8))  # the rest are constant
    seen_hair_off = window[0].copy()
    seen_hair_off[8:] += 0.03  # ordinary scene, the constant region 3 % farther (0.6 m of 20)
    unseen = np.full(dim, 0.5)
    unseen[:8] = 0.98  # informative pixels far outside anything seen
    candidates = np.stack([seen_hair_off, unseen])
    picks = {}
    for scaling in ("none", "pca"):
        fam = Familiarity(FamiliarityConfig(scaling=scaling, pca_components=8, min_points=64,
                                            window=n, samples_per_explore=n), dim)
        fam.add(window)
        fam.step()
        picks[scaling] = fam.least_familiar(candidates)
    assert picks == {"none": 0, "pca": 1}


def _svd_transform(window: np.ndarray, config: FamiliarityConfig):
    """The PCA transform as it was computed before 2026-12-25 (z's SVD): the reference."""
    mean = window.mean(axis=0)
    scale = np.maximum(window.std(axis=0), config.std_floor)
    z = (window - mean) / scale
    n = len(window) - 1
    _, sv, vt = np.linalg.svd(z, full_matrices=False)
    var = sv ** 2 / n
    k, f = config.pca_components, window.shape[1]
    residual_var = max(float(var[k:].sum()) / (f - k), 1.0)
    comps = vt[:k].T
    signs = np.sign(comps[np.abs(comps).argmax(axis=0), np.arange(k)])
    return comps * signs, np.sqrt(np.maximum(var[:k], residual_var)), residual_var


@pytest.mark.parametrize("rows,noise", [(64, 0.02), (512, 0.02), (512, 0.0)])
def test_pca_from_the_leading_eigenpairs_equals_the_svd(rows, noise):
    """Full-rank windows take the k leading eigenpairs, rank-deficient ones (noise 0: rank 6 <
    16) the SVD as before; both give the SVD's transform up to rounding."""
    from agent.learn.familiarity import FeatureTransform
    rng = np.random.default_rng(5)
    # low-rank structure plus noise, as pooled depth frames have; 256 features
    window = rng.random((rows, 6)) @ rng.random((6, 256)) + noise * rng.random((rows, 256))
    cfg = FamiliarityConfig()
    got = FeatureTransform.fit(window, cfg)
    basis, sd, residual_var = _svd_transform(window, cfg)
    np.testing.assert_allclose(got.sd, sd, rtol=1e-9)
    assert got.residual_var == pytest.approx(residual_var, rel=1e-9)
    # the directions the data vary in agree up to rounding (the trailing ones of a rank-6
    # window are an arbitrary basis of the noise, so compare the projections they give)
    np.testing.assert_allclose(np.abs((got.basis[:, :6] * basis[:, :6]).sum(axis=0)), 1.0,
                               atol=1e-9)
    np.testing.assert_allclose(got.basis[:, :6], basis[:, :6], atol=1e-7)  # signs too


def test_guidance_scores_are_the_same_with_the_eigenpair_pca():
    """The log-likelihoods a fitted mixture gives candidates are the SVD reading's, to rounding."""
    from agent.learn.familiarity import FeatureTransform
    rng = np.random.default_rng(6)
    window = rng.random((512, 4)) @ rng.random((4, 256)) + 0.05 * rng.random((512, 256))
    cfg = FamiliarityConfig(pca_components=4)
    fam = Familiarity(cfg, 256)
    fam.add(window)
    fam.step()
    candidates = window[:10] + 0.1 * rng.random((10, 256))
    got, _ = fam.score(candidates)
    basis, sd, residual_var = _svd_transform(window, cfg)
    ref = FeatureTransform(fam.transform.mean, fam.transform.scale, basis, sd, residual_var,
                           cfg.pca_residual)
    fam.transform = ref  # the same mixture scored through the reference transform
    want, _ = fam.score(candidates)
    np.testing.assert_allclose(got, want, rtol=1e-7, atol=1e-7)
    assert np.argmin(got) == np.argmin(want)
