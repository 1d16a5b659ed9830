"""Benchmark outputs: a table of result rows as CSV beside a JSON document (shared by the scripts
in this folder, which import it as a sibling module)."""

from __future__ import annotations

import csv
import json
from pathlib import Path


def write_table(stem: Path, rows: list[dict], document: dict) -> None:
    """``stem``.csv with one line per row (the columns: every key in order of first appearance,
    blank where a row lacks one) and ``stem``.json with ``document``."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    columns: list[str] = []
    for row in rows:
        columns += [k for k in row if k not in columns]
    with open(stem.with_suffix(".csv"), "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)
    stem.with_suffix(".json").write_text(json.dumps(document, indent=2, default=float) + "\n")
