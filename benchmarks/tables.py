"""A benchmark's results as a rich table for the terminal and as markdown rows
for docs/performance.md: one list of formatted rows, two renderings."""

from __future__ import annotations

from collections.abc import Sequence

from rich.table import Table


def rich_table(title: str, columns: Sequence[str], rows: Sequence[Sequence[str]],
               left: int = 0) -> Table:
    """The first ``left`` columns are text (left-aligned), the others numbers."""
    table = Table(title=title)
    for i, col in enumerate(columns):
        table.add_column(col, justify="left" if i < left else "right")
    for row in rows:
        table.add_row(*row)
    return table


def markdown(columns: Sequence[str], rows: Sequence[Sequence[str]], left: int = 0) -> str:
    align = ["---" if i < left else "---:" for i in range(len(columns))]
    lines = [columns, align, *rows]
    return "\n".join("| " + " | ".join(line) + " |" for line in lines)
