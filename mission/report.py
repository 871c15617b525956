"""``kestrel report RUN_DIR...``: the paper's curves and a table from finished training runs.

Runs are grouped by (env, exploration) from their ``config.toml``; each group's seeds give a
mean and a band (min–max over seeds) of the average reward and steps per block of episodes
(the paper's Figures 5 and 6 use 100-episode blocks; ``--block`` sets it). Writes
``OUT/reward.png``, ``OUT/steps.png`` and ``OUT/summary.md`` (first and last ``--window``
episodes per seed, mean ± spread over seeds, ratio to the ε-greedy group; and per run what
its exploration did: mission/exploration_report.py).
"""
from __future__ import annotations

import argparse
import csv
import statistics
import sys
from dataclasses import dataclass, field
from pathlib import Path

from rich.console import Console

from agent.learn import atomic
from mission import cli_output as say


class ReportError(RuntimeError):
    """A user-facing error: exit code 2."""


@dataclass
class Run:
    """One run directory's episodes."""

    path: Path
    env: str
    explore: str
    seed: int
    reward: list[float] = field(default_factory=list)
    steps: list[int] = field(default_factory=list)


def load_run(path: Path) -> Run:
    from agent.learn.config import ConfigError, load_config
    try:
        cfg = load_config(path / "config.toml")
    except ConfigError as exc:
        raise ReportError(f"{path}: {exc}") from None
    run = Run(path, cfg.env_id or Path(cfg.kestrel.world).stem, cfg.explore.kind.value, cfg.seed)
    try:
        with open(path / "episodes.csv", newline="") as f:
            for i, row in enumerate(csv.DictReader(f), start=2):
                if None in row.values() or None in row:
                    raise ReportError(f"{path}/episodes.csv: line {i} is cut short (a run killed "
                                      "mid-write?): kestrel train --resume trims it, or delete "
                                      "that line")
                run.reward.append(float(row["reward"]))
                run.steps.append(int(row["steps"]))
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise ReportError(f"{path}/episodes.csv: unreadable ({exc})") from None
    return run


def blocks(values: list[float], size: int) -> list[float]:
    """Means of consecutive ``size``-episode blocks (a last partial block is dropped unless it
    is the only one)."""
    n = len(values) // size
    if n == 0 and values:
        return [statistics.fmean(values)]
    return [statistics.fmean(values[i * size:(i + 1) * size]) for i in range(n)]


def _mean_spread(xs: list[float]) -> str:
    if not xs:
        return "–"
    if len(xs) == 1:
        return f"{xs[0]:.2f}"
    return f"{statistics.fmean(xs):.2f} ± {statistics.stdev(xs):.2f}"


def summary_table(groups: dict[tuple[str, str], list[Run]], window: int) -> str:
    """Markdown: per group, first/last ``window`` episodes' reward and steps over seeds."""
    lines = [f"| env | exploration | seeds | episodes | reward, first {window} | reward, last "
             f"{window} | steps, first {window} | steps, last {window} | last-{window} reward "
             f"/ ε-greedy | last > first (reward, steps) in seeds |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for (env, explore), runs in sorted(groups.items()):
        f_r = [statistics.fmean(r.reward[:window]) for r in runs if r.reward]
        l_r = [statistics.fmean(r.reward[-window:]) for r in runs if r.reward]
        f_s = [statistics.fmean(r.steps[:window]) for r in runs if r.steps]
        l_s = [statistics.fmean(r.steps[-window:]) for r in runs if r.steps]
        base = groups.get((env, "epsilon"))
        ratio = "–"
        if base and explore != "epsilon":
            b = statistics.fmean(statistics.fmean(r.reward[-window:]) for r in base if r.reward)
            if b:
                ratio = f"{statistics.fmean(l_r) / b:.2f}"
        better = sum(1 for a, b, c, d in zip(f_r, l_r, f_s, l_s) if b > a and d > c)
        eps = ",".join(str(len(r.reward)) for r in runs)
        lines.append(f"| {env} | {explore} | {','.join(str(r.seed) for r in runs)} | {eps} | "
                     f"{_mean_spread(f_r)} | {_mean_spread(l_r)} | {_mean_spread(f_s)} | "
                     f"{_mean_spread(l_s)} | {ratio} | {better}/{len(runs)} |")
    return "\n".join(lines) + "\n"


def plot(groups: dict[tuple[str, str], list[Run]], key: str, block: int, path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    envs = sorted({env for env, _ in groups})
    fig, axes = plt.subplots(1, len(envs), figsize=(6 * len(envs), 4), squeeze=False)
    for ax, env in zip(axes[0], envs):
        for (e, explore), runs in sorted(groups.items()):
            if e != env:
                continue
            curves = [blocks(getattr(r, key), block) for r in runs]
            n = min(len(c) for c in curves)
            if n == 0:
                continue
            arr = np.array([c[:n] for c in curves], float)
            x = (np.arange(n) + 1) * block
            ax.plot(x, arr.mean(axis=0), marker="o", label=f"{explore} ({len(runs)} seeds)")
            if len(runs) > 1:
                ax.fill_between(x, arr.min(axis=0), arr.max(axis=0), alpha=0.2)
        ax.set_title(env)
        ax.set_xlabel(f"episode (end of {block}-episode block)")
        ax.set_ylabel(f"average {'reward' if key == 'reward' else 'steps'} per episode")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    atomic.save_figure(fig, path, dpi=110)
    plt.close(fig)
    return path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="training run directories")
    p.add_argument("--out", default="runs/report", help="output folder (default runs/report)")
    p.add_argument("--block", type=int, default=100, help="episodes per block (default 100)")
    p.add_argument("--window", type=int, default=20,
                   help="first/last episodes compared in the table (default 20)")


def run(args: argparse.Namespace) -> int:
    console = Console()
    try:
        if args.block < 1 or args.window < 1:
            raise ReportError("--block and --window must be >= 1")
        groups: dict[tuple[str, str], list[Run]] = {}
        for d in args.runs:
            r = load_run(Path(d))
            groups.setdefault((r.env, r.explore), []).append(r)
        out = Path(args.out)
        if out.exists() and not out.is_dir():
            raise ReportError(f"--out {out} is a file: give a folder (created if missing)")
        try:
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ReportError(f"--out {out}: cannot create it ({exc.strerror or exc})") from None
        table = summary_table(groups, args.window)
        from mission.exploration_report import exploration_table
        explore_md = exploration_table(args.runs)
        md = [f"# Training report ({len(args.runs)} runs)\n", table,
              ("\n## What the exploration did\n\n" + explore_md) if explore_md else "",
              f"\nBlocks of {args.block} episodes: ![reward](reward.png) ![steps](steps.png)\n",
              "\nRuns:\n"] + [f"- `{r.path}` ({r.explore}, seed {r.seed}, {len(r.reward)} "
                              f"episodes)\n" for rs in groups.values() for r in rs]
        atomic.write_text(out / "summary.md", "".join(md))
        plot(groups, "reward", args.block, out / "reward.png")
        plot(groups, "steps", args.block, out / "steps.png")
    except ReportError as exc:
        say.error("report", str(exc))
        return 2
    except OSError as exc:
        say.error("report", atomic.describe_os_error(exc))
        return 4
    console.print(table)
    if explore_md:
        console.print(explore_md)
    console.print(f"written: {out / 'summary.md'}, {out / 'reward.png'}, {out / 'steps.png'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="kestrel report", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
