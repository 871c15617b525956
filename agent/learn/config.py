"""Configuration of the learner and the trainer: dataclasses, TOML in and out.

One ``TrainConfig`` holds everything the learner needs (a Kestrel run's env settings on top:
agent/learn/kestrel_config.py); ``config.toml`` in a run directory is its
fully resolved form and can be fed back with ``kestrel train --config``. Every field has a
docstring with its unit; the defaults and why they were chosen are in ``docs/learning.md``.
"""
from __future__ import annotations

import dataclasses
import enum
import logging
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .domain import DomainConfig
from .familiarity import FamiliarityConfig
from .replay import ReplayConfig

log = logging.getLogger(__name__)


class ConfigError(ValueError):
    """A config value or key that is not allowed; the message names the field."""


class ExploreKind(enum.Enum):
    """Which exploration strategy picks the actions while training."""

    EPSILON = "epsilon"  #: ε-greedy (the D3QN baseline of Xie et al.)
    CONVERGENCE = "convergence"  #: Algorithm 1 (Masadeh et al.): τ and ζ
    GUIDANCE = "guidance"  #: Algorithm 2: domain network + Bayesian Gaussian mixture


class FamiliarStates(enum.Enum):
    """What guidance's S_V holds: the states the prediction is compared with."""

    VISITED = "visited"
    """The features of visited states s_t drawn from the replay (the paper's reading)."""
    PREDICTED = "predicted"
    """The domain network's predictions D(s_i, a_i) of the drawn transitions: a prediction
    is compared with predictions, so the blur of an uncertain outcome is familiar once such
    outcomes have been predicted before (docs/learning.md, "What S_V holds")."""
    BOTH = "both"
    """Each drawn transition adds both rows: its visited state's features and D's
    prediction of its next state."""


class EpsilonSchedule(enum.Enum):
    """How ε falls from ``epsilon_start`` to ``epsilon_end``."""

    LINEAR = "linear"
    """Linear in training steps over ``epsilon_decay_steps``, then constant (default)."""
    INVERSE_EPISODE = "inverse_episode"
    """The paper's literal line ε = (ε₀ − ε_goal)/episode, read as
    ε = ε_goal + (ε₀ − ε_goal)/episode (episode counted from 1), so it ends at ε_goal."""


class TargetUpdate(enum.Enum):
    """How the target network follows the online network."""

    SOFT = "soft"  #: Polyak θ_tar ← τ·θ + (1 − τ)·θ_tar after every gradient update
    HARD = "hard"  #: θ_tar ← θ every ``target_period_steps`` env steps (the paper's "Set Q_tar = Q")


class LearnThread(enum.Enum):
    """Which thread runs the exploration's own updates (guidance's domain network) under
    ``d3qn.overlap``."""

    ACTING = "acting"  #: the acting thread, right after handing the Q updates over
    LEARNER = "learner"  #: the learner thread, after the Q updates


class Device(enum.Enum):
    """Where the networks live."""

    AUTO = "auto"  #: CUDA when available, else CPU
    CPU = "cpu"
    CUDA = "cuda"


@dataclass
class D3QNConfig:
    """The dueling double DQN update."""

    learning_rate: float = 1e-4
    """Adam step size (Xie et al.'s D3QN: 1e-4); the start of the schedule if
    ``learning_rate_end`` is set."""
    learning_rate_end: float | None = None
    """None: a constant step size. Else the step size falls linearly from ``learning_rate``
    to this over ``learning_rate_decay_steps`` env steps and stays there (SB3's ``lin_``
    schedules): late updates then refine instead of overwriting what was learned."""
    learning_rate_decay_steps: int = 100000
    """Env steps of the linear step-size decay (with ``learning_rate_end``)."""
    gamma: float = 0.99
    """Discount factor per step."""
    batch_size: int = 32
    """Transitions per gradient update."""
    train_every_steps: int = 4
    """One training call every this many env steps (SB3/CleanRL ``train_frequency``)."""
    gradient_steps: int = 1
    """Gradient updates per training call (SB3's ``gradient_steps``): their batches are all
    drawn when the call starts (so with prioritized replay the priorities of one call's
    batches are written back together, after it)."""
    learning_starts_steps: int = 500
    """Env steps before the first update (the replay fills with exploration first)."""
    target_update: TargetUpdate = TargetUpdate.SOFT
    """Soft (Polyak, default) or hard copies (the paper's literal reading)."""
    tau_target: float = 0.005
    """Polyak factor per gradient update for SOFT (Xie et al.: 0.001 per env step with an
    update every step; 0.005 per update at one update per 4 steps is about the same time
    constant in env steps: ~800)."""
    target_period_steps: int = 1000
    """Env steps between hard copies for HARD."""
    double_q: bool = True
    """Double-DQN target: the online network picks argmax at s', the target network values it."""
    dueling: bool = True
    """Dueling heads: Q = V + A − mean over actions of A."""
    huber_delta: float = 1.0
    """Huber (smooth L1) loss threshold; 0 → plain squared error (the paper's literal loss)."""
    max_grad_norm: float = 10.0
    """Gradient-norm clip (0: none)."""
    hidden: int = 512
    """Units of the value and advantage heads (Xie et al.: 512)."""
    mlp_hidden: int = 128
    """Units of the two torso layers for vector observations."""
    overlap: bool = True
    """Run each update on a learner thread while the env steps on: the update sampled at
    step t runs during steps t+1 … t+train_every_steps, and acting uses the weights of the
    previous finished update (one update behind; still deterministic for a seed). False:
    update in line, as CleanRL does."""
    learner_thread: bool = True
    """With overlap: run the handed-over updates on the learner thread (True) or on the acting
    thread at the moment they are handed over (False): the updates, the hand-overs and so the
    whole run are the same bit for bit either way (tests/unit/test_updater.py); False is for
    reading and debugging the algorithm without threads, True is the fast one."""
    explorer_learns_on: LearnThread = LearnThread.LEARNER
    """With overlap: the thread that runs the exploration's own updates on each batch
    (guidance's domain network; the other explorations have none). LEARNER: after the Q
    updates, on the learner thread; ACTING: on the acting thread right after the Q updates
    are handed over. Either way the domain network learns from the same batches in the same
    order and acting predicts with its copy refreshed at the same hand-overs, so a seed gives
    the same run both ways (tested). On the 2-core VM the two measured alike (guidance 23.8 /
    28.7 against 26.1 / 27.8 env steps/s, interleaved; BENCHMARKS.md "Learner, 2026-12-16
    evening"): the update it moves only changes which thread waits."""
    pin_learner: bool = True
    """With overlap and >= 2 CPUs in this process's affinity: the learner thread runs on the
    last CPU alone, the acting thread (and the bridge it starts) on the others, so the update
    is not time-sliced against the detector and the bridge (+6-8 % env steps/s with guidance
    on 2 cores: BENCHMARKS.md, "Learner pinning"). Restored when the run ends."""
    helper_thread: bool = False
    """A second learner thread (agent/learn/helper.py) that the OS runs on whichever CPU is
    free, e.g. the acting thread's while it waits for the learner: each update's Q_tar(s', ·)
    forward and guidance's domain update are queued there, and the learner thread runs any of
    them itself that the helper has not started when it needs the result. The same operations
    on the same tensors either way: a seed gives the same run with and without it, bit for bit
    (tests/unit/test_update_equivalence.py). False (default): the learner thread does it all.
    Measured, 3 interleaved repeats of 1,500 steps, 2-core AMD EPYC VM: under load (others'
    jobs, load 6-10) ε-greedy 29.2 against 26.7 env steps/s, guidance 16.7 against 16.2; on
    the quiet machine (2026-12-25 02:04, 38be4ab) ε-greedy 52.1 against 52.5 and guidance 35.1
    against 37.8 — the helper's domain update fights the acting thread for the second core —
    so it is off unless the machine has a spare core (BENCHMARKS.md, issue 23)."""
    helper_idle_priority: bool = False
    """With helper_thread: run it at ``SCHED_IDLE`` (Linux; only on CPU time nobody else
    wants). False (default): normal priority, sharing the CPUs fairly with the other threads.
    On the shared 2-core VM under load, SCHED_IDLE starved the helper while the learner waited
    for a piece it had started (ε-greedy 19.9 env steps/s against 27.9 without the helper and
    32.9 at normal priority, one interleaved run; BENCHMARKS.md)."""
    helper_all_cpus: bool = True
    """With helper_thread and pin_learner: the helper may run on every CPU of the process (so
    it can move to the learner's CPU while the learner waits for it); False: only on the
    acting thread's CPUs (one run at SCHED_IDLE: ε-greedy faster, guidance 2.5x slower)."""
    compile_update: bool = False
    """``torch.compile`` the learning networks (Q, its target and guidance's domain network)
    when the run starts: compiled once there, on a zero batch (the seconds are the trainer's
    ``compile`` timer), so no update waits for it; if the compile fails the run goes on eager
    with a warning. Same operations, fused: results equal the eager ones to float32 rounding
    (tests/unit/test_update_equivalence.py); the measured speed is in BENCHMARKS.md."""
    prioritized_replay: bool | None = None
    """Rank-based prioritized replay; None: on for guidance (Algorithm 2), off otherwise."""
    beta_anneal_steps: int = 20000
    """Env steps over which the importance-sampling exponent β rises from beta0 to 1."""


@dataclass
class ExploreConfig:
    """Exploration: the strategy and the parameters of each."""

    kind: ExploreKind = ExploreKind.GUIDANCE
    """epsilon | convergence | guidance."""
    epsilon_start: float = 1.0
    """ε₀: exploration probability at the start (ε-greedy and guidance)."""
    epsilon_end: float = 0.05
    """ε_goal: exploration probability at the end of the decay."""
    epsilon_decay_steps: int = 10000
    """Env steps of the LINEAR decay."""
    epsilon_schedule: EpsilonSchedule = EpsilonSchedule.LINEAR
    """LINEAR (default) or the paper's INVERSE_EPISODE."""
    tau_explore_steps: int = 5000
    """τ of Algorithm 1: convergence exploration explores while the step < τ, then exploits."""
    zeta: float = 0.01
    """ζ of Algorithm 1: an action whose convergence error (y − Q(s, a))² is below ζ counts
    as converged and is re-picked (at most |A| re-picks); y = Q_tar(s, a), see docs."""
    guide_after_domain_updates: int = 100
    """Guidance: random exploration until the domain network has had this many updates (an
    untrained D predicts nearly the same state for every action, and guiding by the argmin
    of that noise locked the image chain onto one 'stay' action, 2026-12-22); 0: guide from
    the mixture's first fit, as before."""
    familiar_states: FamiliarStates = FamiliarStates.VISITED
    """Guidance: what S_V holds (:class:`FamiliarStates`): visited states' features, or the
    domain network's predictions of the drawn transitions."""
    domain_train_every_updates: int = 1
    """Guidance: one domain-network update every this many Q updates, on the same replay
    batch (Algorithm 2 optimises D beside Q on each batch)."""
    domain: DomainConfig = field(default_factory=DomainConfig)
    """Guidance: the domain network D(s, a) → predicted features of s'."""
    familiarity: FamiliarityConfig = field(default_factory=FamiliarityConfig)
    """Guidance: the Bayesian Gaussian mixture over S_V."""


@dataclass
class TrainConfig:
    """A whole training run."""

    env_id: str | None = None
    """A registered gymnasium id (e.g. CartPole-v1); None: the Kestrel env, whose own settings
    (``[kestrel]``, ``[env]``) :class:`agent.learn.kestrel_config.KestrelTrainConfig` adds — the
    learner reads none of them (its env source does)."""
    seed: int = 0
    """Seed of everything: networks, replay, exploration, training world seeds (episode i
    flies ``agent.learn.world_seeds.train_world_seed(seed, i)``; validation and test worlds
    are held out and the same for every seed)."""
    episodes: int | None = 100
    """Training episodes (None: bounded by total_steps only)."""
    total_steps: int | None = None
    """Training env steps (None: bounded by episodes only). The run ends at whichever comes first."""
    d3qn: D3QNConfig = field(default_factory=D3QNConfig)
    """The D3QN update."""
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    """Replay memory (``prioritized`` is set from d3qn.prioritized_replay / the strategy)."""
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    """Exploration strategy."""
    eval_every_episodes: int = 25
    """Greedy evaluation on the validation worlds every this many training episodes (0:
    never; ``eval_every_steps`` takes precedence when set)."""
    eval_every_steps: int = 0
    """Greedy evaluation on the validation worlds at the first episode end at or past every
    multiple of this many env steps (0: by ``eval_every_episodes`` instead). Budgets in env
    steps compare methods at the same experience (the paper missions use this)."""
    eval_episodes: int = 3
    """Episodes per validation (the first ``eval_episodes`` validation worlds, the same for
    every trial: agent/learn/world_seeds.py). The best mean picks ``best.pt``."""
    test_episodes: int = 0
    """Episodes of the final test: ``best.pt`` greedy on the first ``test_episodes`` test
    worlds (held out from training and validation; the same for every trial and for the
    baselines). 0: no test."""
    checkpoint_every_episodes: int = 5
    """Checkpoint every this many episodes (and at the end and on a clean stop). It does not
    change the run: every episode end hands the updates in flight over, checkpoint or not
    (tests/unit/test_updater.py)."""
    keep_checkpoints: int = 3
    """How many periodic checkpoints are kept (plus best.pt)."""
    checkpoint_replay: bool = True
    """Save the replay memory in checkpoints (needed for an exact resume)."""
    device: Device = Device.AUTO
    """cpu | cuda | auto (nothing needs a GPU)."""
    torch_threads: int = 1
    """torch intra-op threads of the learner (the bridge renders on the other core)."""
    block_episodes: int = 100
    """Block size of the paper's curves (reward and steps per block) in reports."""

    def __post_init__(self) -> None:
        for name in ("eval_every_episodes", "checkpoint_every_episodes"):
            _check(self, name, getattr(self, name) >= 0, ">= 0")
        _check(self, "eval_episodes", self.eval_episodes >= 1, ">= 1")
        _check(self, "eval_every_steps", self.eval_every_steps >= 0, ">= 0")
        _check(self, "test_episodes", self.test_episodes >= 0, ">= 0")
        _check(self, "keep_checkpoints", self.keep_checkpoints >= 1, ">= 1")
        _check(self, "torch_threads", self.torch_threads >= 1, ">= 1")
        _check(self, "block_episodes", self.block_episodes >= 1, ">= 1")
        if self.episodes is None and self.total_steps is None:
            raise ConfigError("episodes and total_steps: give at least one")
        if self.episodes is not None:
            _check(self, "episodes", self.episodes >= 1, ">= 1")
        if self.total_steps is not None:
            _check(self, "total_steps", self.total_steps >= 1, ">= 1")
        d, e = self.d3qn, self.explore
        for section, obj in (("d3qn", d), ("explore", e), ("replay", self.replay)):
            for f in dataclasses.fields(obj):
                v = getattr(obj, f.name)
                if isinstance(v, float) and not math.isfinite(v):
                    raise ConfigError(f"{section}.{f.name} = {v!r}: must be a finite number")
        _check(d, "learning_rate", d.learning_rate > 0, "> 0", "d3qn")
        if d.learning_rate_end is not None:
            _check(d, "learning_rate_end", 0 <= d.learning_rate_end <= d.learning_rate,
                   "in [0, learning_rate]", "d3qn")
        _check(d, "learning_rate_decay_steps", d.learning_rate_decay_steps >= 1, ">= 1", "d3qn")
        _check(d, "gamma", 0 <= d.gamma <= 1, "in [0, 1]", "d3qn")
        for name in ("batch_size", "train_every_steps", "gradient_steps", "target_period_steps"):
            _check(d, name, getattr(d, name) >= 1, ">= 1", "d3qn")
        _check(d, "learning_starts_steps", d.learning_starts_steps >= 0, ">= 0", "d3qn")
        _check(d, "tau_target", 0 < d.tau_target <= 1, "in (0, 1]", "d3qn")
        _check(d, "huber_delta", d.huber_delta >= 0, ">= 0", "d3qn")
        _check(d, "max_grad_norm", d.max_grad_norm >= 0, ">= 0", "d3qn")
        _check(d, "hidden", d.hidden >= 1, ">= 1", "d3qn")
        _check(d, "mlp_hidden", d.mlp_hidden >= 1, ">= 1", "d3qn")
        _check(d, "beta_anneal_steps", d.beta_anneal_steps >= 1, ">= 1", "d3qn")
        for name in ("epsilon_start", "epsilon_end"):
            _check(e, name, 0 <= getattr(e, name) <= 1, "in [0, 1]", "explore")
        _check(e, "epsilon_decay_steps", e.epsilon_decay_steps >= 1, ">= 1", "explore")
        _check(e, "tau_explore_steps", e.tau_explore_steps >= 0, ">= 0", "explore")
        _check(e, "zeta", e.zeta >= 0 and math.isfinite(e.zeta), ">= 0", "explore")
        _check(e, "domain_train_every_updates", e.domain_train_every_updates >= 1, ">= 1",
               "explore")
        _check(e, "guide_after_domain_updates", e.guide_after_domain_updates >= 0, ">= 0",
               "explore")
        if d.batch_size > self.replay.capacity:
            raise ConfigError(f"d3qn.batch_size = {d.batch_size}: must be <= replay.capacity "
                              f"({self.replay.capacity}), or no batch can ever be drawn")
        if self.total_steps is not None and self.episodes is None and \
                d.learning_starts_steps >= self.total_steps:
            raise ConfigError(f"d3qn.learning_starts_steps = {d.learning_starts_steps}: must be "
                              f"< total_steps ({self.total_steps}), or nothing is ever learnt")
        prioritized = (e.kind is ExploreKind.GUIDANCE if d.prioritized_replay is None
                       else bool(d.prioritized_replay))
        self.replay.prioritized = prioritized


def _check(obj, name: str, ok: bool, rule: str, section: str = "") -> None:
    if not ok:
        where = f"{section}.{name}" if section else name
        raise ConfigError(f"{where} = {getattr(obj, name)!r}: must be {rule}")


# ---------------------------------------------------------------- TOML in
def _hints(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """A TOML value → the field's type (enums by value, tuples, Optionals, nested configs)."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None or (isinstance(value, str) and value.lower() == "none"):
            return None
        errors = []
        for a in args:
            try:
                return _coerce(value, a, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: bad value {value!r}")
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return _from_dict(hint, value, where)
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        if isinstance(value, hint):
            return value
        try:
            return hint(value)
        except ValueError:
            allowed = ", ".join(repr(m.value) for m in hint)
            raise ConfigError(f"{where} = {value!r}: allowed values are {allowed}") from None
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} = {value!r}: expected true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where} = {value!r}: expected an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where} = {value!r}: expected a number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} = {value!r}: expected a string")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where} = {value!r}: expected an array")
        args = typing.get_args(hint)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], where) for v in value)
        if len(args) != len(value):
            raise ConfigError(f"{where} = {value!r}: expected {len(args)} values")
        return tuple(_coerce(v, a, where) for v, a in zip(value, args))
    return value


def _from_dict(cls, data: dict, where: str = ""):
    hints = _hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs = {}
    for key, value in data.items():
        path = f"{where}.{key}" if where else key
        if key not in hints or key not in names:
            raise ConfigError(f"unknown key {path!r}; allowed keys here: {', '.join(names)}")
        kwargs[key] = _coerce(value, hints[key], path)
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        raise ConfigError(f"{where + ': ' if where else ''}{exc}") from None
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where or cls.__name__}: {exc}") from None


def _without_unused_sections(data: dict, where: Path) -> dict:
    """A file of a gymnasium run: its [kestrel] and [env] are dropped — a run's config.toml
    written before 2026-12-25 carries them at the then defaults, never used. When they differ
    from today's defaults a warning says they are ignored (they always were). Everywhere
    else (``--set``, flags, mission files) TrainConfig refuses them."""
    if data.get("env_id") in (None, "none"):
        return data
    out = dict(data)
    from .kestrel_config import EnvConfig, KestrelEnvSpec

    for key, cls in (("kestrel", KestrelEnvSpec), ("env", EnvConfig)):
        table = out.pop(key, None)
        if isinstance(table, dict):
            defaults = tomllib.loads(to_toml(cls()))  # as a file carries them
            if not all(k in defaults and defaults[k] == v for k, v in table.items()):
                log.warning("%s: [%s] is ignored: it configures the Kestrel env and this run "
                            "flies env_id = %r (remove it)", where, key, data["env_id"])
    return out


def _without_retired(data: dict) -> dict:
    """Keys that older config.toml files carry and that mean nothing now: dropped when they
    hold their old default, refused (with what replaced them) when set.

    - ``env.seed`` (until 2026-12-25): the env's own world-seed sequence, a twin of
      ``reset(seed=)``; the trainer passes every episode's world seed
      (agent/learn/world_seeds.py), and a gymnasium caller passes ``reset(seed=)``."""
    env = data.get("env")
    if not (isinstance(env, dict) and "seed" in env):
        return data
    if env["seed"] not in (None, "none"):
        raise ConfigError(f"env.seed = {env['seed']!r}: retired — every episode's world is "
                          "the trial seed's (seed, agent/learn/world_seeds.py); remove it")
    return {**data, "env": {k: v for k, v in env.items() if k != "seed"}}


def config_from_dict(data: dict) -> TrainConfig:
    """A nested dict (parsed TOML) → TrainConfig; ConfigError names a bad key or value. A run
    of the Kestrel env (no ``env_id``) is a :class:`~agent.learn.kestrel_config.KestrelTrainConfig`
    (with its ``[kestrel]`` and ``[env]``, at the defaults where absent); a gymnasium run a
    plain ``TrainConfig``, which refuses those sections.

    ``replay.prioritized`` is not a knob of its own: it is resolved from
    ``d3qn.prioritized_replay`` and the strategy, and written to config.toml as resolved. A
    file that gives it is accepted when it agrees with that resolution (a run's own
    config.toml) and refused when it does not (it used to be overwritten silently)."""
    replay = data.get("replay")
    given = replay.get("prioritized") if isinstance(replay, dict) else None
    from .kestrel_config import KestrelTrainConfig, refuse_env_sections

    data = _without_retired(data)
    if data.get("env_id") in (None, "none"):
        cls = KestrelTrainConfig
    else:
        cls = TrainConfig
        refuse_env_sections(data)
    cfg = _from_dict(cls, data)
    if isinstance(given, bool) and given != cfg.replay.prioritized:
        knob = cfg.d3qn.prioritized_replay
        raise ConfigError(
            f"replay.prioritized = {str(given).lower()} disagrees with the replay this run "
            f"resolves to ({str(cfg.replay.prioritized).lower()}: d3qn.prioritized_replay = "
            f"{'unset' if knob is None else str(knob).lower()}, explore.kind = "
            f"{cfg.explore.kind.value}); set d3qn.prioritized_replay, the one knob")
    return cfg


def config_from_toml(text: str, where: str | Path = "config") -> TrainConfig:
    """A config file's text → TrainConfig, read as files are: keys retired since it was
    written are dropped (``_without_retired``), a gymnasium run's Kestrel sections too
    (``_without_unused_sections``). ConfigError on bad TOML, a bad key or value."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML ({exc})") from None
    return config_from_dict(_without_unused_sections(_without_retired(data), Path(where)))


def load_config(path: str | Path) -> TrainConfig:
    """Read a TOML file into a TrainConfig (ConfigError on a bad file, key or value)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not a text file (byte {exc.start} is not UTF-8): give a TOML "
                          "config") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read ({exc.strerror or exc})") from None
    try:
        return config_from_toml(text, p)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None


def apply_overrides(cfg: TrainConfig, overrides: dict[str, Any]) -> TrainConfig:
    """A copy of ``cfg`` with dotted keys (``"explore.kind"``) set, validated again."""
    data = config_to_dict(cfg)
    for dotted, value in overrides.items():
        node = data
        *parents, leaf = dotted.split(".")
        for i, p in enumerate(parents):
            if node.get(p) is None:  # an absent section (e.g. [env] of a gymnasium run)
                node[p] = {}
            node = node[p]
            if not isinstance(node, dict):
                raise ConfigError(f"{dotted!r}: {'.'.join(parents[:i + 1])} is a value, not a "
                                  "table (no field below it)")
        node[leaf] = value.value if isinstance(value, enum.Enum) else value
    if "env_id" in overrides:  # the env changes: its sections go, unless set here too
        from .kestrel_config import ENV_SECTIONS

        for section in ENV_SECTIONS:
            if not any(k.startswith(section + ".") for k in overrides):
                data.pop(section, None)
    if "replay.prioritized" not in overrides:  # derived: resolved again from the overrides
        data.get("replay", {}).pop("prioritized", None)
    return config_from_dict(data)


# ---------------------------------------------------------------- TOML out
def _plain(value: Any) -> Any:
    if isinstance(value, enum.Enum):
        return value.value
    if dataclasses.is_dataclass(value):
        return {f.name: _plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def config_to_dict(cfg) -> dict:
    """A dataclass config → nested plain dict (enums by value); None stays None."""
    return _plain(cfg)


def _toml_value(v: Any) -> str:
    if v is None:
        return '"none"'
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def to_toml(cfg) -> str:
    """The config as TOML (tables for nested configs; None written as "none")."""
    lines: list[str] = []

    def emit(table: dict, prefix: str) -> None:
        scalars = {k: v for k, v in table.items() if not isinstance(v, dict)}
        subs = {k: v for k, v in table.items() if isinstance(v, dict)}
        if prefix:
            lines.append(f"\n[{prefix}]")
        for k, v in scalars.items():
            lines.append(f"{k} = {_toml_value(v)}")
        for k, v in subs.items():
            emit(v, f"{prefix}.{k}" if prefix else k)

    emit(config_to_dict(cfg), "")
    return "\n".join(lines).lstrip("\n") + "\n"
