"""The logs of a batch: files, directories and globs expanded, each keyed by its content."""

from __future__ import annotations

import glob
import hashlib
from pathlib import Path
from typing import Sequence

from .errors import BatchError

__all__ = ['find_logs', 'content_key', 'LOG_SUFFIXES']

LOG_SUFFIXES = ('.csv', '.mcap', '.db3', '.txt', '.log', '.dat')


def _is_bag_dir(path: Path) -> bool:
    return (path / 'metadata.yaml').is_file() or any(path.glob('*.mcap'))


def find_logs(inputs: Sequence[str]) -> list[Path]:
    """Expand ``inputs`` (paths, directories, globs) into log paths, in order, without repeats.

    A directory is a log itself when it is a rosbag2 bag (metadata.yaml or .mcap files);
    otherwise its files with a log suffix and its bag subdirectories are taken.

    Raises
    ------
    BatchError
        An input that matches nothing, or no log at all.
    """
    found: list[Path] = []
    for text in inputs:
        matches = sorted(Path(m) for m in glob.glob(text)) if glob.has_magic(text) else [Path(text)]
        matches = [m for m in matches if m.exists()]
        if not matches:
            raise BatchError(f'{text}: matches no file or directory')
        for match in matches:
            found.extend(_logs_in(match))
    unique, seen = [], set()
    for path in found:
        key = path.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(path)
    if not unique:
        raise BatchError(f'no logs found in {", ".join(inputs)} (looked for {", ".join(LOG_SUFFIXES)} and bag directories)')
    return unique


def _logs_in(path: Path) -> list[Path]:
    if not path.is_dir() or _is_bag_dir(path):
        return [path]
    out = []
    for child in sorted(path.iterdir()):
        if child.is_dir() and _is_bag_dir(child):
            out.append(child)
        elif child.is_file() and child.suffix.lower() in LOG_SUFFIXES:
            out.append(child)
    return out


def content_key(path: Path, options: str) -> str:
    """SHA-256 of the log's bytes (a bag directory: every file's relative name and bytes) and of the options.

    The name of a single file does not enter: the same log under two names is one log.
    """
    digest = hashlib.sha256(options.encode())
    files = sorted(p for p in path.rglob('*') if p.is_file()) if path.is_dir() else [path]
    for f in files:
        if path.is_dir():
            digest.update(str(f.relative_to(path)).encode())
        with f.open('rb') as handle:
            for block in iter(lambda: handle.read(1 << 20), b''):
                digest.update(block)
    return digest.hexdigest()[:20]
