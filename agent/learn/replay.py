"""Replay memory of the D3QN learner: every frame stored once, stacks rebuilt from indices.

Layout (the frame ring)
-----------------------
Transitions get ids ``t = 0, 1, 2, ...`` over the whole run; the newest ``capacity`` of them are
sampleable. Transition ``t`` keeps its action, reward, terminated flag, episode id, position
``k`` in its episode (0 for the first step after :meth:`FrameReplay.start_episode`) and ONE
frame, the newest frame of s_{t+1} (``next_frame``):

* ``frames``: ring of ``capacity + stack`` next-frames, slot ``t % (capacity + stack)``;
* ``start_frames``: ring of episode-start frames (the frame given to ``start_episode``), slot
  ``episode % len(start_frames)``. It starts with 8 slots and doubles (up to ``capacity + 1``)
  when the start frame it would overwrite still belongs to an episode with a sampleable
  transition, so it only grows with many short episodes: with 500-step episodes it stays at 8;
* transition data and priorities: rings of ``capacity``, slot ``t % capacity``.

Frame number ``p`` of an episode is its start frame for ``p <= 0`` (the padding of gymnasium's
``FrameStackObservation(padding_type="reset")``: after reset [f0, f0, f0, f0], after one step
[f0, f0, f0, f1]) and the next_frame of the episode's transition ``p - 1`` for ``p >= 1``. The
transition at position ``k`` has s_t = frames ``k-stack+1 .. k`` and s_{t+1} = frames
``k-stack+2 .. k+1``, so a stack never reaches across an episode boundary, and the oldest frame a
sampleable transition can need is the next_frame of transition ``t_oldest - stack``: with
``capacity + stack`` slots nothing sampleable ever references an overwritten frame.

Memory: one frame per transition (+ start frames): 50,000 transitions of 84x84 uint8 frames are
~0.35 GB; the per-transition data adds ~33 bytes per transition.

Storage: ``UINT8`` quantises a frame in [frame_low, frame_high] to round(255 (x - low) /
(high - low)) (values outside are clipped; error <= (high - low) / 510), ``FLOAT16`` casts,
``FLOAT32`` is exact. Frames are always passed as values in [frame_low, frame_high], whatever
their dtype.

Priorities (rank-based, Schaul et al. 2016)
-------------------------------------------
Each transition has a priority |TD error| + eps (new ones: the largest priority seen so far, 1.0
at first). On each draw the sampleable transitions are ranked by priority, highest first, by
one full ``np.argsort`` of the ``len(self)`` priorities (ties ranked in argsort's order, which is
deterministic for given priorities), and P(rank r) = r^-alpha / sum_j j^-alpha. The draw is
stratified: the CDF over ranks is cut into ``batch_size`` equal-probability segments and one
rank is drawn uniformly inside each. The importance-sampling weight is
w_i = (N P(i))^-beta / (N P_min)^-beta in (0, 1], P_min the probability of the last rank.

The full sort per draw is exact and needs no bookkeeping; it costs ~0.15 ms at 5,000 (the
paper's size) and ~2 ms at 50,000 (where sample(32) + update_priorities total ~4.7 ms against
~2.6 ms uniform; ``bench/replay.py``), so there is no amortised re-sort. Most of a batch's cost
is building the 2 x 32 stacks (~7 MB of float32) and, with glibc's default heap trimming,
page-faulting those fresh arrays in on every call (see the bench).
"""
from __future__ import annotations

import copy
import enum
import math
import numbers
from dataclasses import dataclass, fields

import numpy as np

_START_SLOTS = 8  # initial size of the episode-start frame ring (grows by doubling)
_STATE_VERSION = 1


class StorageDtype(enum.Enum):
    """How frames are stored."""

    UINT8 = "uint8"
    """Quantised to 0..255 over [frame_low, frame_high] (images in [0, 1])."""
    FLOAT16 = "float16"
    """Half precision."""
    FLOAT32 = "float32"
    """Exact (vector observations)."""


def _real(name: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return float(value)


def _count(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return int(value)


@dataclass
class ReplayConfig:
    """Replay memory settings (validated on creation)."""

    capacity: int = 5000
    """Transitions kept: the most recent ``capacity`` (the paper keeps ~5,000)."""

    prioritized: bool = False
    """Rank-based prioritized replay (Schaul et al. 2016) instead of uniform sampling."""

    alpha: float = 0.7
    """Priority exponent: P(i) ∝ (1 / rank(i))^alpha (0: uniform over ranks)."""

    beta0: float = 0.5
    """Initial importance-sampling exponent, in [0, 1] (the trainer anneals it to 1)."""

    priority_eps: float = 1e-6
    """Added to |TD error| so that no priority is 0 (> 0)."""

    storage: StorageDtype = StorageDtype.UINT8
    """Frame storage dtype (a StorageDtype or its value, e.g. "uint8")."""

    def __post_init__(self):
        self.capacity = _count("capacity", self.capacity, 1)
        if not isinstance(self.prioritized, (bool, np.bool_)):
            raise ValueError(f"prioritized must be a bool, got {self.prioritized!r}")
        self.prioritized = bool(self.prioritized)
        self.alpha = _real("alpha", self.alpha)
        if self.alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {self.alpha}")
        self.beta0 = _real("beta0", self.beta0)
        if not 0.0 <= self.beta0 <= 1.0:
            raise ValueError(f"beta0 must be in [0, 1], got {self.beta0}")
        self.priority_eps = _real("priority_eps", self.priority_eps)
        if self.priority_eps <= 0:
            raise ValueError(f"priority_eps must be > 0, got {self.priority_eps}")
        if isinstance(self.storage, str):
            try:
                self.storage = StorageDtype(self.storage.lower())
            except ValueError:
                raise ValueError(f"storage must be one of {[s.value for s in StorageDtype]}, "
                                 f"got {self.storage!r}") from None
        if not isinstance(self.storage, StorageDtype):
            raise ValueError(f"storage must be a StorageDtype or its value, got {self.storage!r}")


@dataclass
class Batch:
    """A sampled minibatch (B transitions)."""

    obs: np.ndarray  #: float32 (B, *obs_shape) the stacked state s_t
    actions: np.ndarray  #: int64 (B,)
    rewards: np.ndarray  #: float32 (B,)
    next_obs: np.ndarray  #: float32 (B, *obs_shape) s_{t+1}
    terminated: np.ndarray  #: float32 (B,) 1.0 where s_{t+1} is terminal (not for truncation)
    weights: np.ndarray  #: float32 (B,) importance-sampling weights (all 1 for uniform)
    indices: np.ndarray  #: int64 (B,) transition ids for update_priorities


class FrameReplay:
    """Replay that stores each frame ONCE (quantised) and rebuilds stacks from indices.

    Feed it like the env is stepped: ``start_episode(frame)`` with the newest frame of the reset
    observation, then ``add(action, reward, next_frame, terminated, truncated)`` with the newest
    frame of each next observation. ``obs_shape`` is ``(stack, *frame_shape)`` for stack > 1
    and ``frame_shape`` for stack == 1 (e.g. CartPole: frame_shape (4,), stack 1 -> (4,)).
    """

    def __init__(self, config: ReplayConfig, frame_shape: tuple[int, ...], stack: int, *,
                 frame_low: float = 0.0, frame_high: float = 1.0, seed: int | None = None):
        if not isinstance(config, ReplayConfig):
            raise ValueError(f"config must be a ReplayConfig, got {type(config).__name__}")
        self.config = config
        self.frame_shape = tuple(_count("frame_shape entries", d, 1) for d in frame_shape)
        self.stack = _count("stack", stack, 1)
        self.frame_low = _real("frame_low", frame_low)
        self.frame_high = _real("frame_high", frame_high)
        if self.frame_high <= self.frame_low:
            raise ValueError(f"frame_high ({frame_high}) must be > frame_low ({frame_low})")
        self.obs_shape: tuple[int, ...] = ((self.stack, *self.frame_shape) if self.stack > 1
                                           else self.frame_shape)
        cap = config.capacity
        dtype = np.dtype(config.storage.value)
        self._frames = np.zeros((cap + self.stack, *self.frame_shape), dtype)
        self._start_frames = np.zeros((min(_START_SLOTS, cap + 1), *self.frame_shape), dtype)
        self._actions = np.zeros(cap, np.int64)
        self._rewards = np.zeros(cap, np.float32)
        self._terminated = np.zeros(cap, np.bool_)
        self._episode = np.zeros(cap, np.int64)  # episode id of each transition
        self._position = np.zeros(cap, np.int64)  # its index in that episode (0 = first step)
        self._priorities = np.zeros(cap, np.float64)
        self._max_priority = 1.0
        self._num_added = 0  # transitions ever added (= the next transition id)
        self._episode_id = -1  # current episode (-1: start_episode not called yet)
        self._episode_pos = 0  # transitions added in the current episode
        self._needs_start = True
        self._rng = np.random.Generator(np.random.PCG64(seed))
        self._rank_cache: tuple[int, np.ndarray, np.ndarray] | None = None  # (N, P, CDF)

    # ---- filling -------------------------------------------------------------------------

    def _encode(self, frame: np.ndarray, what: str) -> np.ndarray:
        """One frame (frame_shape, values in [low, high]) -> storage dtype."""
        x = np.asarray(frame)
        if x.shape != self.frame_shape:
            raise ValueError(f"{what} has shape {x.shape}, expected {self.frame_shape}")
        if x.dtype.kind == "f" and not np.isfinite(x).all():
            raise ValueError(f"{what} has non-finite values")
        if self.config.storage is StorageDtype.UINT8:
            y = np.subtract(x, self.frame_low, dtype=np.float32)
            y *= np.float32(255.0 / (self.frame_high - self.frame_low))
            np.clip(y, 0.0, 255.0, out=y)
            return np.rint(y, out=y).astype(np.uint8)
        return x

    def start_episode(self, frame: np.ndarray) -> None:
        """Begin an episode with ``frame`` (frame_shape): the newest frame of env.reset's obs.

        Calling it in the middle of an episode is allowed: that episode simply ends there (its
        last transition keeps terminated=False, like a truncation)."""
        q = self._encode(frame, "start frame")
        e = self._episode_id + 1
        slots = len(self._start_frames)
        # oldest episode whose start frame may still be read by a sampleable transition
        oldest = int(self._episode[(self._num_added - len(self)) % self.config.capacity]) \
            if len(self) else e
        if e - slots >= oldest:
            self._grow_start_frames(oldest, e)
        self._start_frames[e % len(self._start_frames)] = q
        self._episode_id, self._episode_pos, self._needs_start = e, 0, False

    def _grow_start_frames(self, oldest: int, e: int) -> None:
        """Double the start ring (at most capacity + 1 slots), keeping episodes oldest..e-1."""
        old = self._start_frames
        grown = np.zeros((min(2 * len(old), self.config.capacity + 1), *self.frame_shape),
                         old.dtype)
        kept = np.arange(oldest, e)
        grown[kept % len(grown)] = old[kept % len(old)]
        self._start_frames = grown

    def add(self, action: int, reward: float, next_frame: np.ndarray, terminated: bool,
            truncated: bool = False) -> int:
        """Store (s_t, a, r, s_{t+1}); s_t ends at the previous frame, s_{t+1} at ``next_frame``.

        Returns the transition id. After ``terminated`` or ``truncated`` the next call must be
        :meth:`start_episode` (RuntimeError otherwise, and before the first start_episode)."""
        if self._episode_id < 0:
            raise RuntimeError("add() before start_episode(): start each episode with its "
                               "reset frame")
        if self._needs_start:
            raise RuntimeError("add() after a terminated/truncated transition: call "
                               "start_episode() with the next reset frame first")
        reward = _real("reward", reward)
        q = self._encode(next_frame, "next_frame")
        t = self._num_added
        s = t % self.config.capacity
        self._frames[t % len(self._frames)] = q
        self._actions[s] = int(action)
        self._rewards[s] = reward
        self._terminated[s] = bool(terminated)
        self._episode[s] = self._episode_id
        self._position[s] = self._episode_pos
        self._priorities[s] = self._max_priority
        self._num_added += 1
        self._episode_pos += 1
        self._needs_start = bool(terminated) or bool(truncated)
        return t

    def __len__(self) -> int:
        """Number of sampleable transitions (<= capacity)."""
        return min(self._num_added, self.config.capacity)

    # ---- reading -------------------------------------------------------------------------

    def _check_ids(self, indices) -> np.ndarray:
        """Transition ids -> int64 (n,); ValueError unless all are sampleable."""
        ids = np.asarray(indices)
        if ids.dtype.kind not in "iu":
            raise ValueError(f"transition ids must be integers, got dtype {ids.dtype}")
        ids = ids.astype(np.int64).reshape(-1)
        lo = self._num_added - len(self)
        if ids.size and (ids.min() < lo or ids.max() >= self._num_added):
            raise ValueError(f"transition ids must be in [{lo}, {self._num_added}) (the "
                             f"sampleable ones), got {ids.min()}..{ids.max()}")
        return ids

    def _window(self, ids: np.ndarray, first: int, count: int) -> np.ndarray:
        """Stored frames (n, count, *frame_shape): episode frame numbers k+first ..
        k+first+count-1 of transitions ``ids`` (k: their positions), start-padded."""
        slots = ids % self.config.capacity
        k = self._position[slots]
        p = (k + first)[:, None] + np.arange(count)  # (n, count) frame numbers
        # frame p >= 1 of the episode is the next_frame of transition (first id) + p - 1
        raw = self._frames[((ids - k)[:, None] + p - 1) % len(self._frames)]
        pad = p <= 0
        if pad.any():
            eps = np.broadcast_to(self._episode[slots][:, None], p.shape)[pad]
            raw[pad] = self._start_frames[eps % len(self._start_frames)]
        return raw

    def _decode(self, raw: np.ndarray) -> np.ndarray:
        """Stored frames (n, stack, *frame_shape) -> float32 (n, *obs_shape), a new array."""
        out = np.empty(raw.shape, np.float32)
        if self.config.storage is StorageDtype.UINT8:
            np.multiply(raw, np.float32((self.frame_high - self.frame_low) / 255.0), out=out)
            if self.frame_low != 0.0:
                out += np.float32(self.frame_low)
        else:
            out[...] = raw
        return out.reshape(len(raw), *self.obs_shape)

    def _stacks(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s_t, s_{t+1}) of transitions ``ids``, float32 (n, *obs_shape) each, from one
        gather of their stack + 1 frames (k-stack+1 .. k+1)."""
        raw = self._window(ids, 1 - self.stack, self.stack + 1)
        return self._decode(raw[:, :-1]), self._decode(raw[:, 1:])

    def obs_at(self, indices: np.ndarray) -> np.ndarray:
        """float32 (n, *obs_shape): the stacked s_t of transitions ``indices`` (ids)."""
        return self._decode(self._window(self._check_ids(indices), 1 - self.stack, self.stack))

    def next_obs_at(self, indices: np.ndarray) -> np.ndarray:
        """float32 (n, *obs_shape): the stacked s_{t+1} of transitions ``indices`` (ids)."""
        return self._decode(self._window(self._check_ids(indices), 2 - self.stack, self.stack))

    def actions_at(self, indices: np.ndarray) -> np.ndarray:
        """int64 (n,): the actions a_t of transitions ``indices`` (ids)."""
        return self._actions[self._check_ids(indices) % self.config.capacity]

    def newest_frames_at(self, indices: np.ndarray) -> np.ndarray:
        """float32 (n, *frame_shape): the newest frame of s_t of transitions ``indices`` — a
        1/stack-sized gather where only the newest frame is needed (guidance's S_V)."""
        raw = self._window(self._check_ids(indices), 0, 1)[:, 0]
        if self.config.storage is StorageDtype.UINT8:
            scale = np.float32((self.frame_high - self.frame_low) / 255.0)
            return raw.astype(np.float32) * scale + np.float32(self.frame_low)
        return raw.astype(np.float32)

    # ---- sampling ------------------------------------------------------------------------

    def _rank_probs(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(P, CDF), float64 (n,) each: P(rank r) ∝ r^-alpha for ranks 1..n (cached per n)."""
        if self._rank_cache is None or self._rank_cache[0] != n:
            w = np.arange(1, n + 1, dtype=np.float64) ** -self.config.alpha
            probs = w / w.sum()
            self._rank_cache = (n, probs, np.cumsum(probs))
        return self._rank_cache[1], self._rank_cache[2]

    def _draw(self, n: int) -> tuple[np.ndarray, np.ndarray | None]:
        """n sampleable ids (int64) and, when prioritized, their P(i) (float64), else None."""
        size = len(self)
        if size == 0:
            raise ValueError("cannot sample from an empty replay")
        if not self.config.prioritized:
            return self._num_added - size + self._rng.integers(0, size, n), None
        probs, cdf = self._rank_probs(size)
        order = np.argsort(-self._priorities[:size])  # slots by priority, highest first
        u = (np.arange(n) + self._rng.random(n)) / n  # one point in each of n CDF segments
        ranks = np.minimum(np.searchsorted(cdf, u, side="right"), size - 1)
        slots = order[ranks]
        last = self._num_added - 1
        ids = last - (last - slots) % self.config.capacity  # newest id stored in each slot
        return ids, probs[ranks]

    def sample(self, batch_size: int, beta: float = 1.0) -> Batch:
        """A batch of ``batch_size`` transitions: uniform (weights 1), or rank-based stratified
        (one per CDF segment) with IS weights (N P(i))^-beta / (N P_min)^-beta."""
        batch_size = _count("batch_size", batch_size, 1)
        beta = _real("beta", beta)
        if beta < 0:
            raise ValueError(f"beta must be >= 0, got {beta}")
        ids, probs = self._draw(batch_size)
        if probs is None:
            weights = np.ones(batch_size, np.float32)
        else:
            p_min = self._rank_probs(len(self))[0][-1]
            weights = ((probs / p_min) ** -beta).astype(np.float32)
        slots = ids % self.config.capacity
        obs, next_obs = self._stacks(ids)
        return Batch(obs=obs, actions=self._actions[slots], rewards=self._rewards[slots],
                     next_obs=next_obs,
                     terminated=self._terminated[slots].astype(np.float32),
                     weights=weights, indices=ids)

    def sample_indices(self, n: int) -> np.ndarray:
        """int64 (n,): transition ids drawn by priority (stratified; uniform when not
        prioritized), e.g. for guidance exploration's S_V."""
        n = _count("n", n, 0)
        if n == 0:
            return np.zeros(0, np.int64)
        return self._draw(n)[0]

    def update_priorities(self, indices: np.ndarray, td_errors: np.ndarray) -> None:
        """Priorities of transitions ``indices`` := |td_errors| + priority_eps (both (B,)).

        Ids of transitions already overwritten are ignored; non-finite td errors raise
        ValueError. (Priorities are kept for uniform replay too, so calling it is harmless.)"""
        ids = np.asarray(indices)
        if ids.dtype.kind not in "iu":
            raise ValueError(f"transition ids must be integers, got dtype {ids.dtype}")
        ids = ids.astype(np.int64).reshape(-1)
        td = np.asarray(td_errors, dtype=np.float64).reshape(-1)
        if td.shape != ids.shape:
            raise ValueError(f"{ids.size} indices but {td.size} td errors")
        if not np.isfinite(td).all():
            raise ValueError("td errors must be finite (got NaN or inf)")
        live = (ids >= self._num_added - len(self)) & (ids < self._num_added)
        prio = np.abs(td[live]) + self.config.priority_eps
        self._priorities[ids[live] % self.config.capacity] = prio
        if prio.size:
            self._max_priority = max(self._max_priority, float(prio.max()))

    # ---- checkpointing -------------------------------------------------------------------

    _ARRAYS = ("frames", "start_frames", "actions", "rewards", "terminated", "episode",
               "position", "priorities")

    def _config_dict(self) -> dict:
        d = {f.name: getattr(self.config, f.name) for f in fields(self.config)}
        d["storage"] = self.config.storage.value
        return d

    def state_dict(self) -> dict:
        """Everything needed to resume exactly (the next sample() draws what this one would):
        numpy arrays (copies), python scalars/str and nested dicts only."""
        state = {"version": _STATE_VERSION, "config": self._config_dict(),
                 "frame_shape": list(self.frame_shape), "stack": self.stack,
                 "frame_low": self.frame_low, "frame_high": self.frame_high,
                 "max_priority": self._max_priority, "num_added": self._num_added,
                 "episode_id": self._episode_id, "episode_pos": self._episode_pos,
                 "needs_start": self._needs_start,
                 "rng": copy.deepcopy(self._rng.bit_generator.state)}
        for name in self._ARRAYS:
            state[name] = getattr(self, "_" + name).copy()
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict`'s output (arrays may be numpy arrays or CPU tensors).

        ValueError with the mismatching item when the configuration, frame shape, stack or an
        array's shape/dtype differs; nothing is changed then."""
        if not isinstance(state, dict):
            raise ValueError(f"replay state must be a dict, got {type(state).__name__}")
        missing = {"version", "config", "frame_shape", "stack", "frame_low", "frame_high",
                   "max_priority", "num_added", "episode_id", "episode_pos", "needs_start",
                   "rng", *self._ARRAYS} - state.keys()
        if missing:
            raise ValueError(f"replay state lacks {sorted(missing)}")
        if state["version"] != _STATE_VERSION:
            raise ValueError(f"replay state version {state['version']}, expected "
                             f"{_STATE_VERSION}")
        mine = {**self._config_dict(), "frame_shape": list(self.frame_shape),
                "stack": self.stack, "frame_low": self.frame_low, "frame_high": self.frame_high}
        theirs = {**dict(state["config"]), "frame_shape": [int(d) for d in state["frame_shape"]],
                  "stack": state["stack"], "frame_low": state["frame_low"],
                  "frame_high": state["frame_high"]}
        for key, value in mine.items():
            if theirs.get(key) != value:
                raise ValueError(f"replay state has {key}={theirs.get(key)!r}, this replay "
                                 f"has {key}={value!r}")
        arrays = {}
        for name in self._ARRAYS:
            mine_arr = getattr(self, "_" + name)
            arr = np.asarray(state[name])
            if name == "start_frames":  # grows: any length 1..capacity + 1
                shape_ok = (arr.ndim == mine_arr.ndim and arr.shape[1:] == mine_arr.shape[1:]
                            and 1 <= len(arr) <= self.config.capacity + 1)
            else:
                shape_ok = arr.shape == mine_arr.shape
            if not shape_ok or arr.dtype != mine_arr.dtype:
                raise ValueError(f"replay state {name!r} is {arr.dtype} {arr.shape}, expected "
                                 f"{mine_arr.dtype} {mine_arr.shape}")
            arrays[name] = np.array(arr, copy=True)
        num_added = _count("num_added", state["num_added"], 0)
        episode_id = _count("episode_id", state["episode_id"], -1)
        episode_pos = _count("episode_pos", state["episode_pos"], 0)
        max_priority = _real("max_priority", state["max_priority"])
        rng = np.random.Generator(np.random.PCG64())
        try:
            rng.bit_generator.state = copy.deepcopy(dict(state["rng"]))
        except (TypeError, ValueError, KeyError) as err:
            raise ValueError(f"replay state 'rng' is not a PCG64 state: {err}") from None
        for name, arr in arrays.items():
            setattr(self, "_" + name, arr)
        self._num_added, self._episode_id, self._episode_pos = num_added, episode_id, episode_pos
        self._needs_start = bool(state["needs_start"])
        self._max_priority = max_priority
        self._rng = rng
        self._rank_cache = None

    @property
    def nbytes(self) -> int:
        """Bytes held by the storage arrays (frames, start frames, transition data, priorities)."""
        return sum(getattr(self, "_" + name).nbytes for name in self._ARRAYS)
