"""One table printer for the benchmarks: a rich table on the terminal, or Markdown for
BENCHMARKS.md (``--markdown``)."""
from __future__ import annotations

from rich.console import Console
from rich.table import Table


def emit(console: Console, title: str, head: list[str], rows: list[list[str]],
         markdown: bool) -> None:
    """Print ``rows`` under ``head``; the first column left-aligned, the others right."""
    if markdown:
        console.print(f"\n**{title}**\n", markup=False, highlight=False)
        lines = ["| " + " | ".join(head) + " |",
                 "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        console.print("\n".join(lines), markup=False, highlight=False, soft_wrap=True)
        return
    t = Table(title=title)
    for i, h in enumerate(head):
        t.add_column(h, justify="left" if i == 0 else "right")
    for r in rows:
        t.add_row(*r)
    console.print(t)
