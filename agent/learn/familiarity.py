"""Familiarity of states: the Bayesian Gaussian mixture G over S_V (Roghair et al., Algorithm 2).

On each exploration step the guidance explorer samples V states from the replay memory, adds
their features (:func:`agent.learn.domain.state_features`) to S_V with :meth:`Familiarity.add`,
calls :meth:`Familiarity.step` (which refits G when due) and, once :attr:`Familiarity.ready`,
executes the action whose predicted next-state features are LEAST likely under G
(:meth:`Familiarity.least_familiar`, the argmin of ``score_samples``).

The space the mixture lives in (:class:`FeatureScaling`): a density over raw pooled pixels with
diagonal covariances is dominated by near-constant pixels (sky, ground) whose variances are
tiny — any prediction that differs there by a hair is "unfamiliar", whatever the action. So
at each fit the window is standardised per feature (mean and standard deviation of the
window, the deviation floored at ``std_floor``) and, by default, projected on the window's
``pca_components`` leading principal directions, whitened (each direction's deviation
floored at one ``std_floor``); the mixture is fitted there and candidates are scored after
the same transform (:class:`FeatureTransform`; ``pca_residual`` adds the probabilistic-PCA
term for what lies outside the subspace). Low-dimensional states (fewer features than
``pca_components``) are only standardised: a per-feature rescale, which a diagonal mixture
follows, so their behaviour is unchanged. ``scaling = "none"`` is the raw space of before.

Deviations from the paper, both for bounded cost: S_V is a sliding window of the most recent
``window`` sampled states (the paper's S_V = S_V ∪ V grows without bound), and G is refitted
every ``refit_every`` exploration steps rather than on every one (warm-started from the last
fit by default). Fits are deterministic given ``seed``.

Scoring with diagonal covariances (the default) does not go through sklearn's
``score_samples`` (input validation and general code paths: ~1.6 ms for 10 points on the
2-core VM) but through :class:`DiagScorer`, the same variational log density precomputed once
per fit (per component a constant and a precision vector; ~0.05 ms). It equals
``score_samples`` to ~1e-12 relative (tests/unit/test_familiarity.py); other covariance types use
``score_samples``.
"""
from __future__ import annotations

import contextlib
import enum
import functools
import logging
import math
import time
import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.linalg
from threadpoolctl import ThreadpoolController

if TYPE_CHECKING:  # scikit-learn is imported where a mixture is built: 1.5-5 s of import that
    # every process importing the learner's config (ε-greedy runs, `kestrel fly`) would pay
    from sklearn.mixture import BayesianGaussianMixture

_LOG = logging.getLogger(__name__)


@functools.cache
def _thread_limiter() -> ThreadpoolController:
    """One controller per process (building it inspects the loaded libraries: ~ms; limiting
    through it then costs ~10 us)."""
    return ThreadpoolController()


class FeatureScaling(enum.Enum):
    """The space the mixture is fitted in (see the module docstring)."""

    NONE = "none"  #: the raw features (before 2026-12-22: pixels dominated by constant ones)
    STANDARDIZE = "standardize"  #: per-feature z-score over the window (std floored)
    PCA = "pca"  #: z-score, then the leading principal directions, whitened (default)


class CovarianceType(enum.Enum):
    """Covariance parameterisation of each mixture component (sklearn's ``covariance_type``)."""

    DIAG = "diag"  #: one variance per feature per component (default; cheap in 256-D)
    FULL = "full"  #: a full F x F matrix per component (costly and ill-conditioned in 256-D)
    SPHERICAL = "spherical"  #: one variance per component
    TIED = "tied"  #: one full F x F matrix shared by all components


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


@dataclass(frozen=True)
class FamiliarityConfig:
    """Settings of :class:`Familiarity` (validated on creation; strings accepted for the enum)."""

    n_components: int = 5
    """Mixture components K (the paper does not state its value)."""
    covariance: CovarianceType = CovarianceType.DIAG
    """Covariance parameterisation of the components."""
    window: int = 512
    """Rows of S_V: a sliding window of the most recent sampled states' features (bounded; the
    paper's S_V grows without bound)."""
    samples_per_explore: int = 32
    """V: states the caller samples from the replay memory per exploration step."""
    refit_every: int = 8
    """Refit the mixture every M exploration steps (the first fit happens as soon as the window
    holds >= ``min_points`` rows)."""
    min_points: int = 64
    """No fit (and no guidance: the caller falls back to a random action) below this many rows
    in the window. At least max(2, n_components)."""
    max_iter: int = 100
    """Most EM iterations per fit."""
    warm_start: bool = True
    """Start each refit from the previous fit's parameters (sklearn ``warm_start``). Not
    with ``scaling = "pca"``: each fit has its own basis, so each starts from k-means."""
    reg_covar: float = 1e-4
    """Added to the covariance diagonals (feature units squared; features lie in [0, 1] for
    images): a floor for constant pixels."""
    seed: int = 0
    """random_state of the mixture's k-means initialisation (0 <= seed < 2**32)."""
    scaling: FeatureScaling = FeatureScaling.PCA
    """The space the mixture is fitted and scored in (:class:`FeatureScaling`)."""
    pca_components: int = 16
    """Principal directions kept by ``scaling = "pca"`` (when the features have more; else
    only standardised). 16 of the 256 pooled pixels hold most of a depth frame's variation."""
    pca_residual: bool = False
    """With ``scaling = "pca"``: also score what lies outside the principal subspace, as an
    isotropic Gaussian (probabilistic PCA). Off by default: outside the subspace lie the
    directions the window never varied in, where the domain network's small, action-specific
    errors then decide the argmin (measured on the image chain, 2026-12-22: guidance took one
    'stay' action 28 times of 28 per episode and never reached the goal)."""
    std_floor: float = 0.05
    """Smallest per-feature standard deviation used when standardising (feature units: for
    depth images a fraction of the depth range, 0.05 = 1 m of 20 m), so that a pixel that
    never varied (sky, ground) does not turn a hair of difference into "unfamiliar"."""
    fit_threads: int | None = 1
    """BLAS/OpenMP threads during a fit (threadpoolctl); None: the libraries' default. 1,
    because more threads fight the bridge and the learner for a small machine's cores
    (BENCHMARKS.md, "Optimiser")."""

    def __post_init__(self):
        try:
            object.__setattr__(self, "scaling", FeatureScaling(self.scaling))
        except ValueError:
            choices = [c.value for c in FeatureScaling]
            raise ValueError(f"scaling must be one of {choices}, got {self.scaling!r}") from None
        floor = self.std_floor
        if not isinstance(floor, (int, float)) or isinstance(floor, bool) \
                or not math.isfinite(floor) or floor <= 0:
            raise ValueError(f"std_floor must be a finite number > 0, got {floor!r}")
        try:
            object.__setattr__(self, "covariance", CovarianceType(self.covariance))
        except ValueError:
            choices = [c.value for c in CovarianceType]
            raise ValueError(f"covariance must be one of {choices}, got {self.covariance!r}") \
                from None
        for name in ("n_components", "window", "samples_per_explore", "refit_every",
                     "min_points", "max_iter", "pca_components"):
            value = getattr(self, name)
            if not _is_int(value) or value < 1:
                raise ValueError(f"{name} must be a positive int, got {value!r}")
        if self.min_points < max(2, self.n_components):
            raise ValueError(f"min_points must be >= max(2, n_components={self.n_components}), "
                             f"got {self.min_points}")
        if self.window < self.min_points:
            raise ValueError(f"window must be >= min_points={self.min_points}, got {self.window}")
        if not isinstance(self.warm_start, bool):
            raise ValueError(f"warm_start must be a bool, got {self.warm_start!r}")  # noqa: TRY004
        reg = self.reg_covar
        if not isinstance(reg, (int, float)) or isinstance(reg, bool) or not math.isfinite(reg) \
                or reg <= 0:
            raise ValueError(f"reg_covar must be a finite number > 0, got {reg!r}")
        if not _is_int(self.seed) or not 0 <= self.seed < 2**32:
            raise ValueError(f"seed must be an int in [0, 2**32), got {self.seed!r}")
        if self.fit_threads is not None and (not _is_int(self.fit_threads) or self.fit_threads < 1):
            raise ValueError(f"fit_threads must be a positive int or None, got {self.fit_threads!r}")


class DiagScorer:
    """log p(x) under a fitted diagonal-covariance BayesianGaussianMixture, as sklearn's
    ``score_samples`` computes it, from constants taken once per fit.

    The variational predictive log density of component k at x (Bishop, PRML §10.2,
    eqs. 10.64-10.66; sklearn normalises its precision to the expected one, P_k = ν_k W_k):

        ln ρ_k(x) = E[ln π_k] + ½ E[ln |Λ_k|] − (D/2) ln 2π − D / (2 β_k)
                    − ½ Σ_f P_kf (x_f − m_kf)²
        E[ln |Λ_k|] = Σ_{i<D} ψ((ν_k − i) / 2) + D ln 2 + ln |P_k| − D ln ν_k

    with E[ln π_k] from the stick-breaking (Dirichlet process) or Dirichlet weight posterior,
    and ln p(x) = logsumexp_k ln ρ_k(x). Everything but the last line is a constant per
    component."""

    def __init__(self, mixture: BayesianGaussianMixture) -> None:
        from scipy.special import digamma

        means = np.asarray(mixture.means_, dtype=np.float64)
        n_features = means.shape[1]
        chol = np.asarray(mixture.precisions_cholesky_, dtype=np.float64)  # (K, D): sqrt(P_k)
        nu = np.asarray(mixture.degrees_of_freedom_, dtype=np.float64)
        beta = np.asarray(mixture.mean_precision_, dtype=np.float64)
        if mixture.weight_concentration_prior_type == "dirichlet_process":
            alpha, beta_w = (np.asarray(v, dtype=np.float64) for v in mixture.weight_concentration_)
            total = digamma(alpha + beta_w)
            rest = np.cumsum(digamma(beta_w) - total)[:-1]  # Σ_{j<k} E[ln(1 − v_j)]
            ln_pi = digamma(alpha) - total + np.concatenate([[0.0], rest])
        else:
            wc = np.asarray(mixture.weight_concentration_, dtype=np.float64)
            ln_pi = digamma(wc) - digamma(wc.sum())
        e_ln_det = (digamma(0.5 * (nu[:, None] - np.arange(n_features)[None])).sum(axis=1)
                    + n_features * math.log(2.0) + 2.0 * np.log(chol).sum(axis=1)
                    - n_features * np.log(nu))
        self.means = means
        """(K, D) component means m_k."""
        self.precisions = chol ** 2
        """(K, D) expected diagonal precisions P_k."""
        self.constants = (ln_pi + 0.5 * e_ln_det - 0.5 * n_features * math.log(2.0 * math.pi)
                          - 0.5 * n_features / beta)
        """(K,) the x-independent part of ln ρ_k."""

    def log_density(self, x: np.ndarray) -> np.ndarray:
        """(n, D) float64 -> (n,) float64 ln p(x)."""
        d = x[:, None, :] - self.means[None]  # (n, K, D)
        log_rho = self.constants - 0.5 * np.einsum("nkd,kd->nk", d * d, self.precisions)
        top = log_rho.max(axis=1, keepdims=True)
        return (top + np.log(np.exp(log_rho - top).sum(axis=1, keepdims=True)))[:, 0]


def _leading_eigenpairs(z: np.ndarray, cov: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k largest eigenvalues (k,) of ``cov`` = z's covariance, largest first, and their
    unit eigenvectors as rows (k, F).

    Only the k leading pairs (LAPACK's syevr): the whole FeatureTransform.fit 7.5 ms against
    39 ms for z's SVD on a 512 x 256 window, one thread (bench/familiarity_fit.py); the same
    directions and variances up to rounding (tests/unit/test_familiarity.py). Where the window
    spans fewer than k directions the rest are an arbitrary basis of its null space: the SVD's
    (as before 2026-12-25, what the image chain's test was measured with); also the SVD if
    syevr fails, and the full eigendecomposition if gesdd does not converge (seen on a Kestrel
    window, 2026-12-22)."""
    f = cov.shape[0]
    try:
        w, v = scipy.linalg.eigh(cov, subset_by_index=(f - k, f - 1), driver="evr")
        if w[0] > 1e-9 * max(float(w[-1]), 1e-300):
            return np.maximum(w[::-1], 0.0), v[:, ::-1].T
    except (np.linalg.LinAlgError, ValueError):
        pass
    try:
        _, sv, svt = np.linalg.svd(z, full_matrices=False)
        return (sv ** 2 / max(len(z) - 1, 1))[:k], svt[:k]
    except np.linalg.LinAlgError:
        w, v = np.linalg.eigh(cov)
        return np.maximum(w[::-1][:k], 0.0), v[:, ::-1][:, :k].T


class FeatureTransform:
    """The map from raw features (n, F) to the mixture's space (n, D), fitted on a window,
    and the part of the density the mixture does not model.

    Standardise: ``z = (x − mean) / scale``, ``mean`` and ``scale`` (F,) the window's mean and
    standard deviation, the deviation floored at ``std_floor`` (NONE: the identity). PCA then
    reads the density of z as probabilistic PCA does (Tipping & Bishop 1999), with the
    Gaussian of the principal subspace replaced by the mixture: ``basis`` (F, D) holds the
    window's D leading principal directions (orthonormal; each column's sign fixed so its
    largest entry is positive), the mixture sees the whitened coordinates ``z @ basis / sd``
    (``sd`` (D,) the directions' standard deviations, floored at σ), and the residual of z
    outside the subspace is an isotropic Gaussian of variance σ² = the mean variance of the
    discarded directions, at least 1 (one ``std_floor`` of raw deviation) — when
    ``pca_residual`` is on. Off (the default), the density is the mixture's over the
    subspace alone: novelty along the directions the window varies in counts (a bar past the
    last position seen), novelty where it never varied does not (and neither does the domain
    network's noise there)."""

    def __init__(self, mean: np.ndarray, scale: np.ndarray, basis: np.ndarray | None = None,
                 sd: np.ndarray | None = None, residual_var: float = 1.0,
                 residual: bool = False) -> None:
        self.residual = bool(residual)
        self.mean = np.asarray(mean, dtype=np.float64)
        self.scale = np.asarray(scale, dtype=np.float64)
        self.basis = None if basis is None else np.asarray(basis, dtype=np.float64)
        self.sd = None if sd is None else np.asarray(sd, dtype=np.float64)
        self.residual_var = float(residual_var)

    @property
    def dim(self) -> int:
        """D, the width of the transformed rows."""
        return len(self.mean) if self.basis is None else self.basis.shape[1]

    @classmethod
    def identity(cls, feature_dim: int) -> "FeatureTransform":
        return cls(np.zeros(feature_dim), np.ones(feature_dim))

    @classmethod
    def fit(cls, window: np.ndarray, config: "FamiliarityConfig") -> "FeatureTransform":
        f = window.shape[1]
        if config.scaling is FeatureScaling.NONE:
            return cls.identity(f)
        mean = window.mean(axis=0)
        scale = np.maximum(window.std(axis=0), config.std_floor)
        if config.scaling is FeatureScaling.STANDARDIZE or config.pca_components >= f:
            return cls(mean, scale)
        z = (window - mean) / scale
        n = max(len(window) - 1, 1)
        k = config.pca_components
        cov = z.T @ z / n  # (F, F): z's covariance
        var, vt = _leading_eigenpairs(z, cov, k)
        residual_var = max((float(np.trace(cov)) - float(var.sum())) / (f - k), 1.0)
        comps = vt.T  # (F, k)
        signs = np.sign(comps[np.abs(comps).argmax(axis=0), np.arange(k)])
        signs[signs == 0] = 1.0
        sd = np.sqrt(np.maximum(var[:k], residual_var))
        return cls(mean, scale, comps * signs, sd, residual_var, config.pca_residual)

    def _z(self, x: np.ndarray) -> np.ndarray:
        return (x - self.mean) / self.scale

    def apply(self, x: np.ndarray) -> np.ndarray:
        """(n, F) → (n, D) float64: the mixture's coordinates."""
        z = self._z(x)
        return z if self.basis is None else (z @ self.basis) / self.sd

    def extra_log_density(self, x: np.ndarray) -> np.ndarray:
        """(n, F) → (n,): what the density of z adds to the mixture's log density of
        :meth:`apply` (x): the whitening's Jacobian and the residual's isotropic Gaussian
        (PCA); 0 otherwise."""
        if self.basis is None:
            return np.zeros(len(x))
        if not self.residual:
            return np.full(len(x), -float(np.log(self.sd).sum()))
        z = self._z(x)
        r = z - (z @ self.basis) @ self.basis.T
        n_res = len(self.mean) - self.basis.shape[1]
        return (-0.5 * np.einsum("nf,nf->n", r, r) / self.residual_var
                - 0.5 * n_res * math.log(2.0 * math.pi * self.residual_var)
                - float(np.log(self.sd).sum()))

    def state_dict(self) -> dict:
        return {"mean": self.mean.copy(), "scale": self.scale.copy(),
                "basis": None if self.basis is None else self.basis.copy(),
                "sd": None if self.sd is None else self.sd.copy(),
                "residual_var": self.residual_var, "residual": self.residual}

    @classmethod
    def from_state_dict(cls, d: dict) -> "FeatureTransform":
        return cls(d["mean"], d["scale"], d.get("basis"), d.get("sd"),
                   float(d.get("residual_var", 1.0)), bool(d.get("residual", False)))


_MIXTURE_ATTRIBUTES = (
    # what score_samples reads
    "n_features_in_", "weight_concentration_", "mean_precision_", "means_",
    "degrees_of_freedom_", "precisions_cholesky_",
    # the rest of the learned state: warm start reads converged_ and lower_bound_
    "weights_", "covariances_", "precisions_", "converged_", "n_iter_", "lower_bound_",
    # priors (recomputed from the data at every fit; kept so a restored mixture is complete)
    "weight_concentration_prior_", "mean_precision_prior_", "mean_prior_",
    "degrees_of_freedom_prior_", "covariance_prior_",
)
"""Fitted attributes of the BayesianGaussianMixture saved by :meth:`Familiarity.state_dict`."""


def _plain(value):
    """A fitted attribute as numpy arrays / python scalars / lists (no numpy scalar types)."""
    if isinstance(value, np.ndarray):
        return value.copy()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return value


class Familiarity:
    """The Bayesian Gaussian mixture G over S_V (sklearn.mixture.BayesianGaussianMixture).

    Features are float rows (n, feature_dim); see :func:`agent.learn.domain.state_features`."""

    def __init__(self, config: FamiliarityConfig, feature_dim: int):
        if not _is_int(feature_dim) or feature_dim < 1:
            raise ValueError(f"feature_dim must be a positive int, got {feature_dim!r}")
        self.config = config
        self.feature_dim = int(feature_dim)
        self._window = np.empty((0, self.feature_dim), dtype=np.float64)
        self._mixture = self._new_mixture()
        self._fitted = False
        self._scorer: DiagScorer | None = None
        self.transform = FeatureTransform.identity(self.feature_dim)
        """Raw features → the mixture's space, refitted with the mixture."""
        self.explore_steps = 0
        """Calls of :meth:`step` so far."""
        self.steps_since_fit = 0
        """Calls of :meth:`step` since the last fit."""
        self.n_fits = 0
        """Fits so far."""
        self.n_unconverged = 0
        """Fits that stopped at ``max_iter`` before converging (logged once, not warned)."""

    def _new_mixture(self) -> BayesianGaussianMixture:
        from sklearn.mixture import BayesianGaussianMixture

        c = self.config
        return BayesianGaussianMixture(
            n_components=c.n_components, covariance_type=c.covariance.value, max_iter=c.max_iter,
            reg_covar=c.reg_covar, warm_start=c.warm_start, random_state=int(c.seed))

    def _rows(self, features: np.ndarray, what: str) -> np.ndarray:
        """(n, F) or one (F,) row -> finite float64 (n, F); ValueError otherwise."""
        x = np.asarray(features, dtype=np.float64)
        if x.ndim == 1:
            x = x[None]
        if x.ndim != 2 or x.shape[1] != self.feature_dim or x.shape[0] == 0:
            raise ValueError(f"{what} must be (n >= 1, {self.feature_dim}), got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError(f"{what} contain non-finite values")
        return x

    @property
    def window(self) -> np.ndarray:
        """S_V, oldest row first: a read-only float64 (n <= config.window, feature_dim) view."""
        view = self._window.view()
        view.flags.writeable = False
        return view

    @property
    def ready(self) -> bool:
        """A fitted mixture exists (guidance is possible)."""
        return self._fitted

    def add(self, features: np.ndarray) -> None:
        """Append (V, feature_dim) rows to the window S_V; the oldest rows beyond
        ``config.window`` are dropped."""
        rows = self._rows(features, "features")
        self._window = np.concatenate([self._window, rows])[-self.config.window:]

    def step(self) -> float | None:
        """Count one exploration step (call it after :meth:`add`) and refit the mixture when due:
        the first time the window holds >= min_points rows, then every refit_every steps.
        Returns the fit's wall time (ms) when it fitted, else None."""
        self.explore_steps += 1
        self.steps_since_fit += 1
        if len(self._window) < self.config.min_points:
            return None
        if self._fitted and self.steps_since_fit < self.config.refit_every:
            return None
        return self._fit()

    def _fit(self) -> float:
        from sklearn.exceptions import ConvergenceWarning

        start = time.perf_counter()
        threads = (contextlib.nullcontext() if self.config.fit_threads is None
                   else _thread_limiter().limit(limits=self.config.fit_threads))
        transform = FeatureTransform.fit(self._window, self.config)
        if transform.dim != self.transform.dim or transform.basis is not None:
            # a new basis: the last fit's parameters live in other coordinates, so they are
            # no start for EM (k-means initialisation instead)
            self._mixture = self._new_mixture()
        self.transform = transform
        with threads, warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            self._mixture.fit(self.transform.apply(self._window))
        self._scorer = self._make_scorer()
        elapsed_ms = (time.perf_counter() - start) * 1e3
        self._fitted = True
        self.steps_since_fit = 0
        self.n_fits += 1
        if not self._mixture.converged_:
            self.n_unconverged += 1
            if self.n_unconverged == 1:
                _LOG.warning("familiarity mixture did not converge within max_iter=%d (further "
                             "non-converged fits are counted in n_unconverged, not logged)",
                             self.config.max_iter)
        return elapsed_ms

    def _make_scorer(self) -> DiagScorer | None:
        return DiagScorer(self._mixture) if self.config.covariance is CovarianceType.DIAG else None

    def log_likelihood(self, features: np.ndarray) -> np.ndarray:
        """(n, feature_dim) -> (n,) float64 log density under G (``score_samples``; for
        diagonal covariances its equal, :class:`DiagScorer`)."""
        if not self._fitted:
            raise RuntimeError("the familiarity mixture is not fitted yet (see ready)")
        return self.score(features)[0]

    def score(self, features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(n, feature_dim) -> ((n,) log density under G, (n, D) the rows in the mixture's
        space), transformed once (guidance needs both for each choice)."""
        if not self._fitted:
            raise RuntimeError("the familiarity mixture is not fitted yet (see ready)")
        raw = self._rows(features, "features")
        rows = self.transform.apply(raw)
        extra = self.transform.extra_log_density(raw)
        dens = (self._scorer.log_density(rows) if self._scorer is not None
                else self._mixture.score_samples(rows))
        return dens + extra, rows

    def mixture_space(self, features: np.ndarray) -> np.ndarray:
        """(n, feature_dim) raw features → (n, D) rows in the space the mixture is fitted in."""
        return self.transform.apply(self._rows(features, "features"))

    def least_familiar(self, candidates: np.ndarray) -> int:
        """Index of the candidate row (n, feature_dim) least likely under G (argmin of
        :meth:`log_likelihood`; ties go to the lowest index). RuntimeError when not ready."""
        return int(np.argmin(self.log_likelihood(candidates)))

    def state_dict(self) -> dict:
        """Window, counters and the fitted mixture's learned attributes, as numpy arrays and
        plain python values only (no pickled sklearn object). A :class:`Familiarity` restored
        with :meth:`load_state_dict` scores identically and refits identically."""
        mixture = None
        if self._fitted:
            mixture = {name: _plain(getattr(self._mixture, name)) for name in _MIXTURE_ATTRIBUTES}
        return {
            "feature_dim": self.feature_dim,
            "n_components": self.config.n_components,
            "covariance": self.config.covariance.value,
            "window": self._window.copy(),
            "explore_steps": self.explore_steps,
            "steps_since_fit": self.steps_since_fit,
            "n_fits": self.n_fits,
            "n_unconverged": self.n_unconverged,
            "mixture": mixture,
            "transform": self.transform.state_dict(),
        }

    def load_state_dict(self, d: dict) -> None:
        """Restore a :meth:`state_dict`. ValueError when its feature_dim, n_components or
        covariance differ from this instance's, or its arrays have the wrong shapes. A window
        longer than ``config.window`` keeps its newest rows."""
        for key, mine in (("feature_dim", self.feature_dim),
                          ("n_components", self.config.n_components),
                          ("covariance", self.config.covariance.value)):
            if d.get(key) != mine:
                raise ValueError(f"familiarity state_dict {key} is {d.get(key)!r}, this "
                                 f"instance's is {mine!r}")
        window = np.asarray(d["window"], dtype=np.float64)
        if window.ndim != 2 or window.shape[1] != self.feature_dim:
            raise ValueError(f"familiarity state_dict window must be (n, {self.feature_dim}), "
                             f"got {window.shape}")
        mixture = self._new_mixture()
        saved = d.get("mixture")
        if saved is not None:
            missing = [name for name in _MIXTURE_ATTRIBUTES if name not in saved]
            if missing:
                raise ValueError(f"familiarity state_dict mixture lacks {missing}")
            t = d.get("transform")
            transform = (FeatureTransform.identity(self.feature_dim) if t is None
                         else FeatureTransform.from_state_dict(t))
            if len(transform.mean) != self.feature_dim:
                raise ValueError(f"familiarity state_dict transform is for "
                                 f"{len(transform.mean)} features, not {self.feature_dim}")
            means = np.asarray(saved["means_"])
            expected = (self.config.n_components, transform.dim)
            if means.shape != expected or saved["n_features_in_"] != transform.dim:
                raise ValueError(f"familiarity state_dict mixture means_ must be {expected}, "
                                 f"got {means.shape}")
            for name in _MIXTURE_ATTRIBUTES:
                value = saved[name]
                if isinstance(value, np.ndarray):
                    value = value.copy()
                elif name == "weight_concentration_" and isinstance(value, list):
                    value = tuple(np.array(v) for v in value)  # sklearn keeps (alpha, beta)
                setattr(mixture, name, value)
        self._mixture = mixture
        self.transform = (transform if saved is not None
                          else FeatureTransform.identity(self.feature_dim))
        self._fitted = saved is not None
        self._scorer = self._make_scorer() if self._fitted else None
        self._window = window[-self.config.window:].copy()
        self.explore_steps = int(d["explore_steps"])
        self.steps_since_fit = int(d["steps_since_fit"])
        self.n_fits = int(d["n_fits"])
        self.n_unconverged = int(d.get("n_unconverged", 0))
