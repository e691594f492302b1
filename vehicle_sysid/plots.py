"""Matplotlib figures of fits: measured vs simulated, residuals, cost per iteration."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from .core.estimation import FitResult
from .core.record import Record
from .io.errors import WriterError

__all__ = ['plot_fit', 'plot_diagnosis', 'plot_running_estimate']


def _pyplot():
    import matplotlib

    matplotlib.use('Agg')  # files only: no display on a vehicle or in CI
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: str | Path) -> None:
    try:
        fig.savefig(path, dpi=110)
    except OSError as err:
        msg = f'{path}: cannot write plot ({err.strerror or err})'
        raise WriterError(msg) from err
    finally:
        plt.close(fig)


def _trajectories_per_record(records: Sequence[Record], trajectories: Sequence) -> list[list]:
    """The fit's trajectories grouped by record: a record fitted as segments has one per segment."""
    groups, k = [], 0
    for rec in records:
        group, rows = [], 0
        while rows < len(rec.time) and k < len(trajectories):
            group.append(trajectories[k])
            rows += len(trajectories[k].times)
            k += 1
        if rows != len(rec.time):
            raise ValueError(f'{rec.name}: the fit has {rows} simulated rows for {len(rec.time)} logged')
        groups.append(group)
    return groups


def plot_fit(path: str | Path, records: Sequence[Record], result: FitResult, title: str = '',
             initial: Sequence[np.ndarray] | None = None) -> None:
    """Measured vs fitted pitch and depth, residuals, and cost per iteration (seed Figs. 3, 5, 6).

    ``initial``: optional simulated outputs (N, 2) per record at the initial guess.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(3, 2, figsize=(11, 9), constrained_layout=True)
    labels = (('pitch', 'deg', np.degrees), ('depth', 'm', lambda v: v))
    for rec_k, (rec, parts) in enumerate(zip(records, _trajectories_per_record(records, result.trajectories))):
        tag = f' [{rec_k}]' if len(records) > 1 else ''
        fitted = np.concatenate([tr.outputs for tr in parts])
        for col, (name, unit, conv) in enumerate(labels):
            meas = rec.measurements[:, col]
            ok = np.isfinite(meas)
            ax = axes[0, col]
            ax.plot(rec.time[ok], conv(meas[ok]), 'k.', ms=4, label=f'measured{tag}')
            for k, tr in enumerate(parts):  # one line per segment: each starts from its own initial state
                ax.plot(tr.times, conv(tr.outputs[:, col]), '-', lw=1.5, color='C0', label=f'fitted{tag}' if k == 0 else None)
            if initial is not None:
                ax.plot(rec.time, conv(initial[rec_k][:, col]), ':', lw=1, label=f'initial guess{tag}')
            ax.set_ylabel(f'{name} ({unit})')
            ax.set_xlabel('time (s)')
            if col == 1:
                ax.invert_yaxis()  # depth positive down, drawn downwards
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            res = conv(fitted[ok, col]) - conv(meas[ok])
            axes[1, col].plot(rec.time[ok], res, '.-', lw=0.8, ms=3, label=f'residual{tag}')
            axes[1, col].axhline(0, color='k', lw=0.5)
            axes[1, col].set_ylabel(f'{name} residual ({unit})')
            axes[1, col].set_xlabel('time (s)')
            axes[1, col].grid(alpha=0.3)
    ax = axes[2, 0]
    ax.semilogy(np.arange(len(result.cost_history)), np.maximum(result.cost_history, 1e-300), 'o-', ms=3)
    ax.set_xlabel('iteration (whole-record stage)')
    ax.set_ylabel('cost eps (Eq. 8)')
    ax.grid(alpha=0.3, which='both')
    ax = axes[2, 1]
    ax.axis('off')
    text = [f'{n:>8s} = {v:+.5g} ± {s:.2g}' for n, v, s in zip(result.parameter_names, result.values, result.std)]
    text += ['', f'cost {result.cost_initial:.3g} -> {result.cost:.3g} in {result.iterations} iterations',
             f'fit: pitch {result.fit_percent["pitch"]:.2f} %, depth {result.fit_percent["depth"]:.2f} %',
             result.message]
    ax.text(0, 1, '\n'.join(text), va='top', family='monospace', fontsize=8)
    fig.suptitle(title or 'output-error fit')
    _save(plt, fig, path)


def plot_diagnosis(path: str | Path, d, title: str = '') -> None:
    """Residuals and their autocorrelation (with bounds) before and after, and both models' fits."""
    plt = _pyplot()
    fig, axes = plt.subplots(3, 2, figsize=(11, 9), constrained_layout=True)
    for col, name in enumerate(('pitch', 'depth')):
        for summary, label, style in ((d.before, 'base model', '-'), (d.after, 'with ' + (', '.join(e.name for e in d.effects) or 'nothing'), '-')):
            res = summary.residuals[name]
            axes[0, col].plot(res.lags, res.autocorrelation, style, marker='o', ms=3, label=f'{label} (p = {res.p_value:.3g})')
            axes[0, col].axhspan(-res.bound, res.bound, color='0.85', zorder=0)
        axes[0, col].set_title(f'{name} residual autocorrelation (99 % band shaded)')
        axes[0, col].set_xlabel('lag (samples)')
        axes[0, col].legend(fontsize=8)
        for result, label in ((d.base, 'base'), (d.final, 'after')):
            e = np.concatenate([rec_meas_minus_sim(r, tr, col) for r, tr in zip(d.records, result.trajectories)])
            axes[1, col].plot(e * (57.29577951308232 if col == 0 else 1.0), lw=0.8, label=label)
        axes[1, col].set_ylabel(f'{name} residual ({"deg" if col == 0 else "m"})')
        axes[1, col].set_xlabel('measured sample')
        axes[1, col].legend(fontsize=8)
        for result, label, style in ((d.base, 'base', '--'), (d.final, 'after', '-')):
            sim = np.concatenate([tr.outputs[:, col] for tr in result.trajectories])
            axes[2, col].plot(sim * (57.29577951308232 if col == 0 else 1.0), style, lw=1, label=f'simulated, {label}')
        meas = np.concatenate([r.measurements[:, col] for r in d.records])
        axes[2, col].plot(meas * (57.29577951308232 if col == 0 else 1.0), 'k.', ms=2, label='measured')
        axes[2, col].set_ylabel(f'{name} ({"deg" if col == 0 else "m"})')
        axes[2, col].set_xlabel('row (segments end to end)')
        axes[2, col].legend(fontsize=8)
    fig.suptitle(f'{title}: verdict {d.verdict}')
    _save(plt, fig, path)


def rec_meas_minus_sim(record: Record, trajectory, col: int) -> np.ndarray:
    meas = record.measurements[:, col]
    ok = np.isfinite(meas)
    return meas[ok] - trajectory.outputs[ok, col]


def plot_running_estimate(path: str | Path, history: Sequence[dict], truth: dict[str, float], title: str = '') -> None:
    """Each coefficient's running estimate with its +-2 sigma band against time, the truth dashed.

    ``history``: ``{'time': s, 'coefficients': {name: {'value', 'std'}}}`` per refit.
    """
    plt = _pyplot()
    names = list(truth)
    fig, axes = plt.subplots(5, 2, figsize=(11, 12), sharex=True)
    t = np.array([h['time'] for h in history])
    for ax, name in zip(axes.ravel(), names):
        v = np.array([h['coefficients'][name]['value'] for h in history], dtype=float)
        s = np.array([np.nan if h['coefficients'][name]['std'] is None else h['coefficients'][name]['std'] for h in history], dtype=float)
        ax.fill_between(t, v - 2 * s, v + 2 * s, color='tab:blue', alpha=0.25, label='+-2 sigma')
        ax.plot(t, v, 'o-', color='tab:blue', ms=3, label='running estimate')
        ax.axhline(truth[name], color='k', ls='--', lw=1, label='truth')
        ax.set_ylim(*_estimate_limits(truth[name], v))
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc='best')
    for ax in axes[-1]:
        ax.set_xlabel('time (s)')
    fig.suptitle(title or 'running estimate')
    fig.tight_layout()
    _save(plt, fig, path)
    plt.close(fig)


def _estimate_limits(truth: float, values: np.ndarray) -> tuple[float, float]:
    """y range of one coefficient's panel: +-150 % of the truth, widened to hold every
    estimate (an estimate the model's missing effect bends far off must still show); a
    band wider than that is cut."""
    scale = max(abs(truth), 1e-12)
    finite = values[np.isfinite(values)]
    lo = min(truth - 1.5 * scale, *finite) if finite.size else truth - 1.5 * scale
    hi = max(truth + 1.5 * scale, *finite) if finite.size else truth + 1.5 * scale
    pad = 0.05 * (hi - lo)
    return lo - pad, hi + pad


def plot_fleet(path: str | Path, rows: Sequence[dict], title: str = 'batch', order: str = 'input order') -> None:
    """Each coefficient across logs (value +- 1.96 std, unbounded ones hollow), and the status counts.

    ``rows`` are a batch's result rows (``vehicle_sysid.batch.store``) in ``order`` (the x axis label).
    """
    from .core.coefficients import COEFFICIENT_NAMES

    plt = _pyplot()
    fig, axes = plt.subplots(4, 3, figsize=(13, 11), constrained_layout=True)
    index = np.arange(len(rows))
    for ax, name in zip(axes.ravel(), COEFFICIENT_NAMES):
        values = np.array([r.get(name) if r.get(name) is not None else np.nan for r in rows], dtype=float)
        std = np.array([r.get(f'{name}_std') if r.get(f'{name}_std') is not None else np.nan for r in rows], dtype=float)
        bounded = np.isfinite(std)
        ax.errorbar(index[bounded], values[bounded], yerr=1.96 * std[bounded], fmt='o', ms=3, lw=0.8, capsize=2)
        ax.plot(index[~bounded], values[~bounded], 'o', mfc='none', ms=4, color='0.5', label='not determined')
        ax.set_title(name, fontsize=9)
        ax.set_xlabel(f'log ({order})')
        ax.grid(alpha=0.3)
    ax = axes.ravel()[len(COEFFICIENT_NAMES)]
    counts: dict[str, int] = {}
    for r in rows:
        label = r.get('verdict') or r['status']
        counts[label] = counts.get(label, 0) + 1
    ax.bar(list(counts), list(counts.values()), color='C1')
    ax.set_title('status / verdict', fontsize=9)
    ax.tick_params(axis='x', labelrotation=30, labelsize=8)
    axes.ravel()[-1].axis('off')
    fig.suptitle(f'{title}: {len(rows)} logs, each coefficient with its 95 % interval')
    _save(plt, fig, path)
