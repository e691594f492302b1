"""Time of one Levenberg-Marquardt iteration's damped steps, block-eliminated against the
whole augmented least squares, on multiple-shooting Jacobians (what sets
``estimation.BLOCKS_FROM``).

    .venv/bin/python benchmarks/bench_step_solvers.py

Random block-sparse Jacobians shaped like a segmented fit's: ``rows`` per segment, four
starting-state columns per segment on its own rows, ``shared`` model columns on every
row (scaled over six decades), three prior-like rows; per iteration the solver is built
once and two dampings are solved (LM tries 1-2 per iteration).  Median of 30, in this
process; the two steps agree to 1e-9 (checked here too).
"""

from __future__ import annotations

import vehicle_sysid  # noqa: F401  (first: it keeps BLAS single-threaded; see its __init__)

# isort: split

import sys
from pathlib import Path

import numpy as np

from vehicle_sysid.core.step_rules import ColumnBlocks, _AugmentedSolver, _BlockSolver

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_kernel import _median_time  # noqa: E402

CASES = [(2, 200, 11), (3, 200, 11), (4, 200, 11), (6, 200, 11), (12, 200, 11), (24, 200, 10)]


def jacobian(n_blocks: int, rows: int, shared: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray, ColumnBlocks]:
    rng = np.random.default_rng(seed)
    n = n_blocks * rows + 3
    jac = np.zeros((n, shared + 4 * n_blocks))
    jac[:, :shared] = rng.normal(size=(n, shared)) * np.logspace(-4, 2, shared)
    blocks = []
    for k in range(n_blocks):
        r0, c0 = k * rows, shared + 4 * k
        jac[r0:r0 + rows, c0:c0 + 4] = rng.normal(size=(rows, 4)) * np.array([1e-3, 1.0, 10.0, 100.0])
        blocks.append((r0, r0 + rows, c0, c0 + 4))
    scale = np.sqrt(np.sum(jac**2, axis=0))
    return jac, rng.normal(size=n), scale, ColumnBlocks(tuple(blocks), jac.shape[1])


def main() -> None:
    print(f'{"segments":>8} {"rows":>5} {"shared":>6} {"block (ms)":>11} {"augmented (ms)":>15}')
    for n_blocks, rows, shared in CASES:
        jac, r, scale, blocks = jacobian(n_blocks, rows, shared)
        steps = {}

        def iteration(solver_class, *extra):
            solver = solver_class(jac, scale, r, *extra)
            steps[solver_class] = [solver.step(1e-3), solver.step(1e-2)]

        block = 1e3 * _median_time(lambda: iteration(_BlockSolver, blocks), 30)
        augmented = 1e3 * _median_time(lambda: iteration(_AugmentedSolver), 30)
        for a, b in zip(steps[_BlockSolver], steps[_AugmentedSolver]):
            assert np.max(np.abs(scale * (a - b))) <= 1e-9 * np.max(np.abs(scale * b))
        print(f'{n_blocks:>8} {rows:>5} {shared:>6} {block:>11.2f} {augmented:>15.2f}')


if __name__ == '__main__':
    main()
