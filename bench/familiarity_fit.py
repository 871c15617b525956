"""Guidance's mixture refit, by part: the PCA of the S_V window and the whole fit.

A refit happens every ``familiarity.refit_every`` exploration steps on the acting thread, so
its cost is paid inside ``act``. This bench times, on a synthetic window shaped like pooled
depth features (a few smooth image modes plus pixel noise: full rank, as real windows are),
z's SVD (the PCA before 2026-12-25) against ``FeatureTransform.fit`` as it is now (the k
leading eigenpairs of z's covariance, LAPACK syevr, after standardising), and the whole
``Familiarity`` fit. Medians over repeats, one BLAS thread (as
``fit_threads`` = 1 runs it). Prints a table with the ratio.

    python bench/familiarity_fit.py [--rows 512] [--repeats 15] [--markdown]
"""
from __future__ import annotations

import argparse
import platform

import sys
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console  # noqa: E402

from agent.learn.familiarity import Familiarity, FamiliarityConfig, FeatureTransform  # noqa: E402
from bench.tables import emit  # noqa: E402
from bench.timing import median_s  # noqa: E402
from mission.provenance import cpu_model  # noqa: E402


def _window(rows: int, seed: int) -> np.ndarray:
    """(rows, 256) features with the structure of pooled depth frames: a few smooth modes
    (ground, obstacles at varying range) plus pixel noise, in [0, 1]."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:16, 0:16] / 15.0
    modes = np.stack([yy, xx, yy * xx, np.sin(3 * xx), np.cos(4 * yy), (xx - 0.5) ** 2,
                      np.exp(-((xx - 0.5) ** 2 + (yy - 0.6) ** 2) / 0.05), yy ** 3])
    coef = rng.random((rows, len(modes)))
    x = coef @ modes.reshape(len(modes), -1) / len(modes) + 0.03 * rng.random((rows, 256))
    return np.clip(x, 0, 1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    args = ap.parse_args()
    cfg = FamiliarityConfig()
    w = _window(args.rows, 0)
    z = (w - w.mean(0)) / np.maximum(w.std(0), cfg.std_floor)
    f, k = z.shape[1], cfg.pca_components
    with threadpool_limits(1):
        svd = 1e3 * median_s(lambda: np.linalg.svd(z, full_matrices=False), args.repeats)
        now = 1e3 * median_s(lambda: FeatureTransform.fit(w, cfg), args.repeats)

        def fit():
            fam = Familiarity(cfg, f)
            fam.add(w)
            fam.step()
        whole = 1e3 * median_s(fit, args.repeats)
    cpu = cpu_model() or platform.machine()
    emit(Console(), f"window {args.rows} x {f}, k = {k}, one thread, {cpu}, medians of "
         f"{args.repeats}", ["part", "ms", "x SVD"],
         [["z's SVD (the PCA before 2026-12-25)", f"{svd:.2f}", "1.00"],
          ["FeatureTransform.fit (now: standardise + k leading eigenpairs)", f"{now:.2f}",
           f"{svd / now:.2f}"],
          ["whole Familiarity fit (transform + BGMM)", f"{whole:.2f}", ""]], args.markdown)


if __name__ == "__main__":
    main()
