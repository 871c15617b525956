"""bench/update_roofline.py: its FLOP count is the update's real arithmetic, and it prints both
tables."""
from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import numpy as np
import torch

from agent.learn.config import D3QNConfig
from agent.learn.d3qn import D3QN

BENCH = Path(__file__).resolve().parents[2] / "bench" / "update_roofline.py"


def _load_bench():
    spec = importlib.util.spec_from_file_location("bench_update_roofline", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return mod


def _conv_macs_per_sample(obs_shape):
    """Multiply-adds of the Nature-DQN torso for one (C, H, W) state, from its layer shapes."""
    c, h, w = obs_shape
    macs = []
    for out_c, k, s in ((32, 8, 4), (64, 4, 2), (64, 3, 1)):
        h, w = (h - k) // s + 1, (w - k) // s + 1
        macs.append(h * w * out_c * k * k * c)
        c = out_c
    return macs, c * h * w


def test_flops_match_the_layer_shapes():
    bench = _load_bench()
    obs_shape, n_actions, batch = (4, 84, 84), 10, 4
    torch.manual_seed(0)
    agent = D3QN(obs_shape, n_actions, D3QNConfig())
    b = bench.random_batch(np.random.default_rng(0), batch, obs_shape, n_actions)
    flops = bench.update_flops(agent, b)
    layer_macs, feat = _conv_macs_per_sample(obs_shape)
    conv_macs = sum(layer_macs)
    hidden = agent.online.advantage[0].out_features
    fc_macs = feat * hidden * 2 + hidden * (n_actions + 1)  # both heads' hidden and output
    # three forward passes: Q(s') and Q_tar(s') without gradients, Q(s) with
    assert flops["convolutions, forward"] == 3 * batch * conv_macs * 2
    assert flops["fully connected, forward (addmm)"] == 3 * batch * fc_macs * 2
    # the backward: the weight gradients of every layer, the input gradients of all but the
    # first convolution (the state needs none)
    assert flops["convolutions, backward"] == batch * (conv_macs + sum(layer_macs[1:])) * 2
    assert flops["total"] >= sum(v for k, v in flops.items() if k != "total")


def test_prints_both_tables(capsys):
    bench = _load_bench()
    assert bench.main(["--repeats", "2", "--batch", "2", "--markdown"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^\| GFLOP per update \(FlopCounterMode\) \| [0-9.]+ \|$", out, re.M), out
    assert re.search(r"^\| update ÷ peak SGEMM rate \| [0-9.]+ \|$", out, re.M), out
    for row in ("convolutions, forward", "fully connected, backward (mm)", "Adam (fused)"):
        assert re.search(rf"^\| {re.escape(row)} \| [0-9.]+ \| [0-9]+ \|", out, re.M), (row, out)
