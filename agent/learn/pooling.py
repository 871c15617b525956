"""Area pooling of images by two small matrix products: the same windows and values as
``torch.nn.functional.adaptive_avg_pool2d``, several times faster on CPU.

Output pixel (i, j) of an (H, W) -> (h, w) pooling is the mean of input rows
``floor(i H / h) .. ceil((i + 1) H / h) - 1`` and columns ``floor(j W / w) .. ceil((j + 1) W / w) - 1``
(adaptive_avg_pool2d's windows). A mean over a rectangle is a row mean of column means, so
the pooling is ``P_h @ x @ P_w^T`` with P_h (h, H) and P_w (w, W) holding 1/window-length on
each window. Measured on the 2-core VM (one thread, BENCHMARKS.md "Domain pooling"): a
(32, 4, 84, 84) batch to 42 x 42 took 20 ms with adaptive_avg_pool2d and 4 ms this way; one
frame plane to 16 x 16, 1.9 against 0.4 ms. Results agree with adaptive_avg_pool2d within
float32 rounding (summation order differs: ~1e-7 on values in [0, 1]; tests/unit/test_pooling.py).

Both memory layouts are pooled without a layout copy: NCHW tensors as ``P_h @ x @ P_w^T`` over
the last two dims; channels-last ones with few channels (NHWC in memory, as the Q network's
batches) as ``P_h`` over the rows of the (N, H, W*C) view, then one product with
``kron(P_w^T, I_C)`` over the (W*C) columns, returning a channels-last result (3.1 ms for the
batch above; pooling column by column with C = 4 trailing took 15).
"""
from __future__ import annotations

import functools

import torch


@functools.lru_cache(maxsize=64)
def pooling_matrix(n_in: int, n_out: int, dtype: torch.dtype = torch.float32,
                   device: str = "cpu") -> torch.Tensor:
    """(n_out, n_in): row i averages inputs floor(i n_in / n_out) .. ceil((i+1) n_in / n_out) - 1.

    Cached per (sizes, dtype, device); read-only by convention (callers never write it)."""
    if n_in < 1 or n_out < 1:
        raise ValueError(f"pooling sizes must be >= 1, got {n_in} -> {n_out}")
    p = torch.zeros(n_out, n_in, dtype=torch.float64)
    for i in range(n_out):
        start = (i * n_in) // n_out
        end = -((-(i + 1) * n_in) // n_out)  # ceil
        p[i, start:end] = 1.0 / (end - start)
    return p.to(dtype=dtype, device=device)


_KRON_MAX_CHANNELS = 8
"""Channels-last inputs with more channels than this are pooled as NCHW (after a copy): the
kron matrix grows with C squared."""


@functools.lru_cache(maxsize=64)
def _column_kron(n_in: int, n_out: int, channels: int, dtype: torch.dtype,
                 device: str) -> torch.Tensor:
    """(n_in * C, n_out * C) = kron(P^T, I_C): pools the W axis of an (.., W*C) NHWC row."""
    p = pooling_matrix(n_in, n_out, dtype, device)
    return torch.kron(p.T.contiguous(), torch.eye(channels, dtype=dtype, device=device))


def _is_channels_last(x: torch.Tensor) -> bool:
    return (x.ndim == 4 and 1 < x.shape[1] <= _KRON_MAX_CHANNELS
            and x.is_contiguous(memory_format=torch.channels_last) and not x.is_contiguous())


def area_pool(x: torch.Tensor, out_hw: tuple[int, int]) -> torch.Tensor:
    """Area-average (..., H, W) float images to (..., h, w) (adaptive_avg_pool2d's windows).

    A channels-last (N, C, H, W) input gives a channels-last output; any other input a
    contiguous one. Sizes equal to the input's are returned unchanged (no copy)."""
    if not x.is_floating_point():
        raise TypeError(f"area_pool needs a floating-point tensor, got {x.dtype}")
    if x.ndim < 2:
        raise ValueError(f"area_pool needs (..., H, W), got shape {tuple(x.shape)}")
    h_in, w_in = int(x.shape[-2]), int(x.shape[-1])
    h, w = int(out_hw[0]), int(out_hw[1])
    if (h, w) == (h_in, w_in):
        return x
    device = str(x.device)
    ph = pooling_matrix(h_in, h, x.dtype, device)
    if _is_channels_last(x):
        n, c = int(x.shape[0]), int(x.shape[1])
        nhwc = x.permute(0, 2, 3, 1)  # contiguous (N, H, W, C)
        rows = torch.matmul(ph, nhwc.reshape(n, h_in, w_in * c))  # (N, h, W*C)
        cols = rows.reshape(n * h, w_in * c) @ _column_kron(w_in, w, c, x.dtype, device)
        return cols.reshape(n, h, w, c).permute(0, 3, 1, 2)  # channels-last (N, C, h, w)
    pw = pooling_matrix(w_in, w, x.dtype, device)
    return torch.matmul(torch.matmul(ph, x), pw.T)
