"""Which world each episode flies: the training, validation and test sets.

A world seed picks a layout (where the obstacles stand: the sim reset's layout seed) and an
episode within it (start pose, lighting, the person's look and path: the sim reset's world
seed). Kestrel uses the same number for both, so one integer names one episode's whole world.
The three sets are disjoint ranges, all below 2**24 (a float32 COMMAND_LONG param carries
them exactly):

==========  ==================  ==========================================================
set         range               who flies it
==========  ==================  ==========================================================
train       [0, 8,000,000)      training episode i of trial seed s: ``train_world_seed``
validation  [8,000,000, 12 M)   greedy evaluations during training; they pick ``best.pt``
test        [12,000,000, 16 M)  the final greedy test of ``best.pt``, and the baselines
==========  ==================  ==========================================================

Validation and test worlds do not depend on the trial seed: every method, every seed and
every baseline flies the same ones, so their returns are paired.
"""
from __future__ import annotations

import enum

SEED_SPACE = 8_000_000
"""Size of the training range; world seeds go through a float32 MAVLink param (< 2**24)."""
VALIDATION_BASE = 8_000_000
"""First validation world seed."""
TEST_BASE = 12_000_000
"""First test world seed."""
HELD_OUT_SIZE = 4_000_000
"""Worlds in each held-out set."""


class WorldSet(enum.Enum):
    """Which set an episode's world comes from (eval.csv's ``split`` column)."""

    TRAIN = "train"
    VALIDATION = "val"
    TEST = "test"


def train_world_seed(seed: int, episode: int) -> int:
    """World seed of training episode ``episode`` (from 0) of trial seed ``seed``."""
    return (int(seed) * 100_003 + int(episode)) % SEED_SPACE


def validation_world_seed(j: int) -> int:
    """World seed of validation episode ``j`` (from 0); the same for every trial."""
    return VALIDATION_BASE + int(j) % HELD_OUT_SIZE


def test_world_seed(j: int) -> int:
    """World seed of test episode ``j`` (from 0); the same for every trial and baseline."""
    return TEST_BASE + int(j) % HELD_OUT_SIZE


def world_seed(which: WorldSet, j: int, seed: int = 0) -> int:
    """World seed of episode ``j`` of set ``which`` (``seed``: the trial seed, train only)."""
    which = WorldSet(which)
    if which is WorldSet.TRAIN:
        return train_world_seed(seed, j)
    if which is WorldSet.VALIDATION:
        return validation_world_seed(j)
    return test_world_seed(j)


def world_set_of(world_seed_value: int) -> WorldSet:
    """The set a world seed belongs to."""
    s = int(world_seed_value)
    if s < SEED_SPACE:
        return WorldSet.TRAIN
    if s < TEST_BASE:
        return WorldSet.VALIDATION
    return WorldSet.TEST
