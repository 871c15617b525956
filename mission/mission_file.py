"""Mission files: what is flown, as TOML.

A mission names a training setup (the ``[train]`` table: any ``TrainConfig`` field, as in a
run's ``config.toml``, applied over the defaults) and how it is compared: which explorations,
how many seeds, which hand-written baselines are flown on the same evaluation seeds, the block
size of the curves, and the paper's figures to print beside ours. Shipped missions live in
``mission/missions/`` (``quickstart``, ``paper-simple``, ``paper-complex``, ``endurance``);
``--mission NAME`` finds them, ``--mission FILE`` reads a user's own.

Everything is checked when the file is read — an unknown key, a wrong type or a value out of
range is a :class:`MissionError` naming the key — before any process starts.

    [mission]
    name = "paper-simple"
    description = "…"
    explorations = ["epsilon", "convergence", "guidance"]
    seeds = 3                      # 0, 1, 2  (or an explicit list: [0, 4, 7])
    jobs = "auto"                  # trials at once: an integer, or "auto" (one per CPU)
    block_episodes = 20
    baselines = ["reactive", "random"]
    baseline_episodes = 10

    [paper]                        # the paper's figures for this setup (text in summary.md)
    reward_ratio_guidance_vs_epsilon = 1.5
    note = "…"

    [train]                        # TrainConfig over the defaults
    episodes = 100
    [train.kestrel]
    world = "simple"

    [endurance]                    # only for `kestrel endurance --mission …`
    minutes = 30.0
"""
from __future__ import annotations

import os

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MISSIONS_DIR = Path(__file__).resolve().parent / "missions"
ARMS: dict[str, dict[str, Any]] = {
    "epsilon": {"explore.kind": "epsilon", "d3qn.prioritized_replay": False},
    "epsilon_per": {"explore.kind": "epsilon", "d3qn.prioritized_replay": True},
    "convergence": {"explore.kind": "convergence", "d3qn.prioritized_replay": False},
    "guidance": {"explore.kind": "guidance", "d3qn.prioritized_replay": True},
}
"""The arms a mission can compare, as TrainConfig overrides. ``epsilon_per`` is ε-greedy with
guidance's rank-based prioritized replay: beside ``guidance`` it tells the exploration's
effect from the replay's (guidance uses prioritized replay, Algorithm 2)."""
EXPLORATIONS = tuple(ARMS)


def arm_of(explore_kind: str, prioritized: bool) -> str:
    """The arm name of a run's exploration kind and replay (``epsilon`` + prioritized →
    ``epsilon_per``; an unusual pairing gets a suffix: ``guidance_uniform``)."""
    for name, over in ARMS.items():
        if over["explore.kind"] == explore_kind and over["d3qn.prioritized_replay"] == prioritized:
            return name
    return f"{explore_kind}_{'per' if prioritized else 'uniform'}"
BASELINES = ("reactive", "random")


class MissionError(ValueError):
    """A mission file that cannot be flown; the message names the file and the key."""


@dataclass(frozen=True)
class PaperFigures:
    """What the paper reports for a setup (printed beside the measured table)."""

    reward_ratio_guidance_vs_epsilon: float | None = None
    """Guidance's average reward over D3QN ε-greedy's in the last 100-episode block."""
    steps_guidance: float | None = None
    """Guidance's average steps per episode in the last block."""
    steps_epsilon: float | None = None
    """D3QN ε-greedy's average steps per episode in the last block."""
    note: str = ""
    """Where the figures come from (the paper's section or figure)."""


@dataclass(frozen=True)
class Mission:
    """A parsed, validated mission file."""

    name: str
    """Short name (also the default output folder's name)."""
    path: Path
    """The file it was read from."""
    description: str = ""
    """One paragraph for people."""
    explorations: tuple[str, ...] = ("guidance",)
    """Arms to train (:data:`ARMS`: epsilon | epsilon_per | convergence | guidance)."""
    seeds: tuple[int, ...] = (0,)
    """Seeds of the trials (each exploration is trained once per seed)."""
    jobs: int | None = 1
    """Trials run at once on this machine (each a bridge + agent pair on its own cores); None
    (``jobs = "auto"`` in the file): one per CPU this process may use (:func:`resolve_jobs`)."""
    baselines: tuple[str, ...] = ()
    """Hand-written policies flown on the test worlds the trials' ``best.pt`` is tested on
    (reactive | random)."""
    baseline_episodes: int = 10
    """Test worlds each baseline flies (the trials' ``train.test_episodes`` when that is
    set: the same worlds)."""
    paper: PaperFigures = field(default_factory=PaperFigures)
    """The paper's figures for this setup."""
    train: dict[str, Any] = field(default_factory=dict)
    """The ``[train]`` table: TrainConfig fields over the defaults (validated; a
    ``mission.block_episodes`` in the file is written here as ``block_episodes``)."""
    endurance: dict[str, Any] = field(default_factory=dict)
    """The ``[endurance]`` table (keys of ``kestrel endurance``'s flags)."""

    def train_config(self, explore: str | None = None, seed: int | None = None):
        """The TrainConfig of one trial (``explore``/``seed`` over the mission's table)."""
        from agent.learn.config import apply_overrides, config_from_dict
        cfg = config_from_dict(self.train)
        over: dict[str, Any] = {}
        if explore is not None:
            over.update(ARMS[explore] if explore in ARMS else {"explore.kind": explore})
        if seed is not None:
            over["seed"] = seed
        return apply_overrides(cfg, over) if over else cfg

    @property
    def block_episodes(self) -> int:
        """Episodes per block of the curves (Figures 5 and 6 use 100): the trials'
        ``TrainConfig.block_episodes``, which ``mission.block_episodes`` sets."""
        return self.train_config().block_episodes


_MISSION_KEYS = {"name", "description", "explorations", "seeds", "jobs", "block_episodes",
                 "baselines", "baseline_episodes"}
_TOP_KEYS = {"mission", "paper", "train", "endurance"}


def find_mission(name_or_path: str | Path) -> Path:
    """A shipped mission's name (``paper-simple``) or a file path → the file's path."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    shipped = MISSIONS_DIR / f"{name_or_path}.toml"
    if p.suffix != ".toml" and len(p.parts) == 1 and shipped.is_file():
        return shipped  # a shipped name, even where a folder of that name is in the way
    if p.suffix == ".toml" or p.exists():
        what = "is a folder, not a mission file" if p.is_dir() else "does not exist"
        raise MissionError(f"mission file {p} {what}")
    names = ", ".join(sorted(q.stem for q in MISSIONS_DIR.glob("*.toml")))
    raise MissionError(f"no mission {str(name_or_path)!r}: shipped missions are {names}, "
                       "or give a .toml file")


def _int(where: str, v: Any, minimum: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < minimum:
        raise MissionError(f"{where} = {v!r}: must be an integer >= {minimum}")
    return v


def parse_jobs(v: Any, *, text: bool = False) -> int | None:
    """Trials at once: an integer >= 1, or "auto" (None). ``text``: ``v`` is a command line's
    word ("2", "auto"). ValueError when it is neither."""
    if v == "auto":
        return None
    if text and isinstance(v, str) and v.strip().lstrip("+").isdigit():
        v = int(v)
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ValueError(v)
    return v


def _jobs(where: str, v: Any) -> int | None:
    try:
        return parse_jobs(v)
    except ValueError:
        raise MissionError(f'{where} = {v!r}: must be an integer >= 1 or "auto"') from None


def resolve_jobs(jobs: int | None) -> int:
    """Trials at once: ``jobs``, or for None ("auto") one per CPU of this process's affinity
    (on 2 cores two trials finish 1.54x sooner than one at a time: BENCHMARKS.md, "Parallel
    trials")."""
    if jobs is not None:
        return jobs
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _names(where: str, v: Any, allowed: tuple[str, ...], allow_empty: bool) -> tuple[str, ...]:
    if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
        raise MissionError(f"{where} = {v!r}: must be a list of names from {', '.join(allowed)}")
    bad = [x for x in v if x not in allowed]
    if bad:
        raise MissionError(f"{where}: unknown {bad[0]!r}; allowed: {', '.join(allowed)}")
    if len(set(v)) != len(v):
        raise MissionError(f"{where} = {v!r}: names repeat")
    if not v and not allow_empty:
        raise MissionError(f"{where}: must name at least one")
    return tuple(v)


def parse_mission(data: dict, path: Path) -> Mission:
    """A parsed TOML document → Mission (MissionError naming the key on anything wrong)."""
    from agent.learn.config import ConfigError, config_from_dict
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise MissionError(f"unknown table {sorted(unknown)[0]!r}; allowed: "
                           f"{', '.join(sorted(_TOP_KEYS))}")
    m = data.get("mission")
    if not isinstance(m, dict):
        raise MissionError("missing [mission] table (name, explorations, seeds, …)")
    bad = set(m) - _MISSION_KEYS
    if bad:
        raise MissionError(f"unknown key mission.{sorted(bad)[0]}; allowed: "
                           f"{', '.join(sorted(_MISSION_KEYS))}")
    name = m.get("name", path.stem)
    if not isinstance(name, str) or not name or "/" in name:
        raise MissionError(f"mission.name = {name!r}: must be a non-empty name without '/'")
    desc = m.get("description", "")
    if not isinstance(desc, str):
        raise MissionError("mission.description: must be a string")
    seeds_v = m.get("seeds", 1)
    if isinstance(seeds_v, list):
        seeds = tuple(_int(f"mission.seeds[{i}]", s, 0) for i, s in enumerate(seeds_v))
        if not seeds or len(set(seeds)) != len(seeds):
            raise MissionError(f"mission.seeds = {seeds_v!r}: must be distinct and non-empty")
    else:
        seeds = tuple(range(_int("mission.seeds", seeds_v, 1)))
    paper_v = data.get("paper", {})
    if not isinstance(paper_v, dict):
        raise MissionError("[paper] must be a table")
    try:
        paper = PaperFigures(**paper_v)
    except TypeError:
        allowed = ", ".join(PaperFigures.__dataclass_fields__)
        raise MissionError(f"unknown key in [paper]; allowed: {allowed}") from None
    for k, v in paper_v.items():
        if k == "note" and not isinstance(v, str):
            raise MissionError("paper.note: must be a string")
        if k != "note" and (isinstance(v, bool) or not isinstance(v, (int, float)) or v <= 0):
            raise MissionError(f"paper.{k} = {v!r}: must be a number > 0")
    train = data.get("train", {})
    if not isinstance(train, dict):
        raise MissionError("[train] must be a table")
    if "block_episodes" in m:  # what mission files say; the trials' config holds it
        block = _int("mission.block_episodes", m["block_episodes"], 1)
        if train.get("block_episodes", block) != block:
            raise MissionError(f"mission.block_episodes = {block} and train.block_episodes = "
                               f"{train['block_episodes']!r} disagree: give one")
        train = {**train, "block_episodes": block}
    try:
        train_cfg = config_from_dict(train)
    except ConfigError as exc:
        raise MissionError(f"train: {exc}") from None
    if train_cfg.env_id is not None and m.get("baselines"):
        raise MissionError(f"mission.baselines = {m['baselines']!r}: the hand-written baselines "
                           f"fly the Kestrel env, not train.env_id = {train_cfg.env_id!r}; "
                           "remove them")
    endurance = data.get("endurance", {})
    if not isinstance(endurance, dict):
        raise MissionError("[endurance] must be a table")
    return Mission(
        name=name, path=path, description=desc,
        explorations=_names("mission.explorations", m.get("explorations", ["guidance"]),
                            EXPLORATIONS, allow_empty=False),
        seeds=seeds, jobs=_jobs("mission.jobs", m.get("jobs", 1)),
        baselines=_names("mission.baselines", m.get("baselines", []), BASELINES,
                         allow_empty=True),
        baseline_episodes=_int("mission.baseline_episodes", m.get("baseline_episodes", 10), 1),
        paper=paper, train=train, endurance=endurance)


def load_mission(name_or_path: str | Path) -> Mission:
    """Read and validate a mission (a shipped name or a file); MissionError on any problem,
    its message starting with the file's path."""
    path = find_mission(name_or_path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise MissionError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(f"{path}: not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise MissionError(f"{path}: not a text file") from None
    try:
        return parse_mission(data, path)
    except MissionError as exc:
        raise MissionError(f"{path}: {exc}") from None
