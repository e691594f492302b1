"""The output directory of a batch: one JSON per finished log, and the tables built from them.

``DIR/logs/KEY.json`` is written to a temporary name and renamed, so it is either whole
or absent: a batch killed at any moment keeps every log that finished, and a re-run
skips them (the key is the log's content and the options).  ``results.csv`` and
``results.parquet`` are rebuilt from those files, one row per log, in input order.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from typing import Any, Iterator

from ..core.coefficients import COEFFICIENT_NAMES
from .errors import BatchError

__all__ = ['ResultStore', 'COLUMNS']

#: the table's columns, in order
COLUMNS = (['log', 'status', 'error', 'cost', 'converged', 'iterations', 'elapsed_s', 'start_time']
           + [f'{n}{suffix}' for n in COEFFICIENT_NAMES for suffix in ('', '_std', '_low', '_high')]
           + ['verdict', 'effect', 'key'])


def _clean(value: Any) -> Any:
    """JSON without NaN or infinity (null instead), recursively."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


class ResultStore:
    """``DIR`` with ``logs/`` (one JSON per finished log) and the tables."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self.logs = self.directory / 'logs'
        try:
            self.logs.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise BatchError(f'{self.directory}: cannot create the output directory ({err.strerror or err})') from err

    def done(self, key: str) -> bool:
        return (self.logs / f'{key}.json').is_file()

    def write(self, key: str, doc: dict[str, Any]) -> None:
        """Store one log's result atomically (temporary file, fsync, rename)."""
        final = self.logs / f'{key}.json'
        tmp = final.with_suffix('.json.tmp')
        try:
            with tmp.open('w', encoding='utf-8') as handle:
                handle.write(json.dumps(_clean({**doc, 'row': {**doc['row'], 'key': key}}), indent=1, allow_nan=False) + '\n')
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(tmp, final)
        except OSError as err:
            raise BatchError(f'{final}: cannot write ({err.strerror or err})') from err

    def read(self, key: str) -> dict[str, Any]:
        return json.loads((self.logs / f'{key}.json').read_text(encoding='utf-8'))

    def rows(self, keys: list[str] | None = None) -> Iterator[dict[str, Any]]:
        """Rows of the given keys in that order (default: every stored log, by log name)."""
        if keys is None:
            docs = (json.loads(p.read_text(encoding='utf-8')) for p in self.logs.glob('*.json'))
            yield from sorted((d['row'] for d in docs), key=lambda r: r['log'])
            return
        for key in keys:
            if self.done(key):
                yield self.read(key)['row']

    def write_tables(self, keys: list[str] | None = None) -> tuple[Path, Path]:
        """results.csv and results.parquet of the given logs (streamed: one row in memory at a time for the CSV)."""
        csv_path, parquet_path = self.directory / 'results.csv', self.directory / 'results.parquet'
        columns: dict[str, list[Any]] = {c: [] for c in COLUMNS}
        with csv_path.open('w', newline='', encoding='utf-8') as handle:
            writer = csv.DictWriter(handle, fieldnames=COLUMNS, extrasaction='ignore')
            writer.writeheader()
            for row in self.rows(keys):
                writer.writerow({c: ('' if row.get(c) is None else row.get(c)) for c in COLUMNS})
                for c in COLUMNS:
                    columns[c].append(row.get(c))
        _write_parquet(parquet_path, columns)
        return csv_path, parquet_path


def _write_parquet(path: Path, columns: dict[str, list[Any]]) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    text = {'log', 'status', 'error', 'verdict', 'effect', 'key'}
    arrays = {}
    for name, values in columns.items():
        if name in text:
            arrays[name] = pa.array(values, type=pa.string())
        elif name == 'converged':
            arrays[name] = pa.array(values, type=pa.bool_())
        elif name == 'iterations':
            arrays[name] = pa.array(values, type=pa.int64())
        else:
            arrays[name] = pa.array(values, type=pa.float64())
    pq.write_table(pa.table(arrays), path)
