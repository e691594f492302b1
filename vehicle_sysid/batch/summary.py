"""The fleet view of a batch: each coefficient across logs, and verdict counts."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from ..core.coefficients import COEFFICIENT_NAMES
from .store import ResultStore

__all__ = ['summary_table', 'summary_rows']


def summary_rows(store: ResultStore, keys: list[str] | None = None) -> list[dict[str, Any]]:
    return list(store.rows(keys))


def summary_table(rows: list[dict[str, Any]]) -> str:
    """One line per log: status and each coefficient's value; then the status (and verdict) counts."""
    name_width = min(max([len(Path(r['log']).name) for r in rows] + [3]), 40)
    lines = [f'{"log":<{name_width}}  {"status":<13}' + ''.join(f'{n:>12}' for n in COEFFICIENT_NAMES)]
    for r in rows:
        values = ''.join(f'{r[n]:>12.4g}' if isinstance(r.get(n), float) else f'{"-":>12}' for n in COEFFICIENT_NAMES)
        lines.append(f'{Path(r["log"]).name[:name_width]:<{name_width}}  {r["status"]:<13}{values}')
    counts: dict[str, int] = {}
    for r in rows:
        counts[r['status']] = counts.get(r['status'], 0) + 1
    lines.append('status: ' + ', '.join(f'{k} {v}' for k, v in sorted(counts.items())))
    verdicts: dict[str, int] = {}
    for r in rows:
        if r.get('verdict'):
            verdicts[r['verdict']] = verdicts.get(r['verdict'], 0) + 1
    if verdicts:
        lines.append('verdicts: ' + ', '.join(f'{k} {v}' for k, v in sorted(verdicts.items())))
    errors = [f'  {Path(r["log"]).name}: {r["error"]}' for r in rows if r['status'] == 'error']
    if errors:
        lines += ['errors:', *errors]
    return '\n'.join(lines)
