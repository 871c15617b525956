"""area_pool: adaptive_avg_pool2d's windows and values, in both memory layouts."""
from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from agent.learn.domain import state_features
from agent.learn.pooling import area_pool, pooling_matrix


def test_pooling_matrix_windows_by_hand():
    # 5 -> 2: windows floor(0)..ceil(2.5)-1 = 0..2 and floor(2.5)..ceil(5)-1 = 2..4 (overlap)
    p = pooling_matrix(5, 2, torch.float64)
    assert torch.allclose(p, torch.tensor([[1 / 3, 1 / 3, 1 / 3, 0, 0],
                                           [0, 0, 1 / 3, 1 / 3, 1 / 3]], dtype=torch.float64))
    assert torch.equal(pooling_matrix(4, 2, torch.float64),
                       torch.tensor([[0.5, 0.5, 0, 0], [0, 0, 0.5, 0.5]], dtype=torch.float64))
    with pytest.raises(ValueError):
        pooling_matrix(0, 2)


@pytest.mark.parametrize("shape,out_hw", [((3, 4, 84, 84), (42, 42)), ((3, 1, 84, 84), (16, 16)),
                                          ((2, 4, 84, 84), (16, 16)), ((5, 84, 84), (16, 16)),
                                          ((2, 3, 13, 7), (5, 3)), ((1, 2, 6, 6), (6, 6))])
@pytest.mark.parametrize("channels_last", [False, True])
def test_equals_adaptive_avg_pool2d(shape, out_hw, channels_last):
    torch.manual_seed(0)
    x = torch.rand(*shape)
    if channels_last and x.ndim == 4:
        x = x.contiguous(memory_format=torch.channels_last)
    ref = F.adaptive_avg_pool2d(x, out_hw)
    out = area_pool(x, out_hw)
    assert out.shape == ref.shape
    assert torch.allclose(out, ref, atol=1e-6, rtol=0)
    if channels_last and x.ndim == 4 and shape[1] > 1 and out_hw != shape[-2:]:
        assert out.is_contiguous(memory_format=torch.channels_last)


def test_a_constant_image_pools_to_itself_and_integers_are_refused():
    assert torch.allclose(area_pool(torch.full((1, 1, 84, 84), 0.25), (16, 16)),
                          torch.full((1, 1, 16, 16), 0.25))
    with pytest.raises(TypeError):
        area_pool(torch.zeros(1, 1, 8, 8, dtype=torch.uint8), (4, 4))


def test_state_features_pool_the_newest_frame_of_either_layout():
    torch.manual_seed(1)
    obs = torch.rand(6, 4, 84, 84)
    ref = F.adaptive_avg_pool2d(obs[:, -1:], (16, 16)).flatten(1)
    for x in (obs, obs.contiguous(memory_format=torch.channels_last), obs.numpy()):
        f = state_features(x, (16, 16))
        assert f.shape == (6, 256)
        assert torch.allclose(f, ref, atol=1e-6, rtol=0)
    assert torch.allclose(state_features(obs[0], (16, 16)), ref[:1], atol=1e-6, rtol=0)
