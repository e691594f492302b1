"""The output-error problem: which numbers are estimated, and residuals with their Jacobian.

A :class:`ParameterLayout` says how the estimated vector ``theta`` maps onto the model's
parameters and the records' starting states; an :class:`OutputErrorProblem` evaluates
the weighted residuals ``sqrt(A) (y_simulated - y_measured)`` over the measured cells
and, on request, their exact Jacobian from the forward sensitivities.  Step rules
(:mod:`.step_rules`) and the uncertainty methods (:mod:`.uncertainty`) only see
``evaluate(theta, jacobian) -> Evaluation``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from .errors import DataError, ModelError, SimulationDiverged
from .model import ModelAtParameters, PitchPlaneModel
from .prior import GaussianPrior
from .record import Record
from .segments import SegmentGrid, segment_model, segment_output_sensitivities, segment_states
from .simulation import InputSignal, Trajectory, simulate, with_sensitivities

__all__ = ['INITIAL_STATE_NAMES', 'ParameterLayout', 'Evaluation', 'OutputErrorProblem', 'Unphysical', 'starting_states']

INITIAL_STATE_NAMES = ('chi0', 'theta0', 'q0', 'xi0')


class Unphysical(SimulationDiverged):
    """A trial point whose mass matrix no real vehicle has (rejected like a divergence)."""

    def __init__(self, why: str) -> None:
        super().__init__(why, 0.0, 'parameters')

    def __reduce__(self):
        return Unphysical, (str(self),)


def starting_states(records: Sequence[Record], estimate: Sequence[Sequence[str]], length: float) -> tuple[list[np.ndarray], list[list[str]]]:
    """Starting [chi0, theta0, q0, xi0] per record and which of them are estimated.

    ``estimate`` lists, per record, the states asked to be estimated.  A record's known
    ``initial_state`` is used as given; otherwise theta0 and xi0 come
    from the first measurements (a state whose first row is missing is always estimated)
    and chi0, q0 start at zero.
    """
    starts, estimated = [], []
    for rec, asked in zip(records, estimate):
        est = list(asked)
        if rec.initial_state is not None:
            starts.append(rec.initial_state.copy())
        else:
            x0 = np.zeros(4)
            for col, arr, scale, name in ((1, rec.pitch, 1.0, 'theta0'), (3, rec.depth, 1.0 / length, 'xi0')):
                ok = np.flatnonzero(np.isfinite(arr))
                x0[col] = arr[ok[0]] * scale if ok.size else 0.0
                if (not ok.size or ok[0] != 0) and name not in est:
                    est.append(name)
            starts.append(x0)
        estimated.append([s for s in INITIAL_STATE_NAMES if s in est])
    return starts, estimated


@dataclass(frozen=True)
class ParameterLayout:
    """Where each estimated number lives.

    Attributes
    ----------
    p_start : ndarray (n_parameters,)
        Every model parameter; the free ones are overwritten by ``theta``.
    model_index : ndarray of int (n_model_free,)
        Indices of the free model parameters in the model's order.
    starts : tuple of ndarray (4,)
        Starting [chi0, theta0, q0, xi0] per record; estimated entries are overwritten.
    state_slots : tuple of tuple of int
        Per record, which of the four starting states are estimated (0..3).
    names : tuple of str
        Names of theta's entries: model parameters, then ``chi0[k]`` ... per record
        (no suffix for a single record).
    """

    p_start: np.ndarray
    model_index: np.ndarray
    starts: tuple[np.ndarray, ...]
    state_slots: tuple[tuple[int, ...], ...]
    names: tuple[str, ...]

    @classmethod
    def build(cls, model: PitchPlaneModel, free: Sequence[str], p_start: np.ndarray, starts: Sequence[np.ndarray],
              estimated_states: Sequence[Sequence[str]]) -> 'ParameterLayout':
        slots = tuple(tuple(INITIAL_STATE_NAMES.index(n) for n in e) for e in estimated_states)
        names = list(free)
        for k, e in enumerate(estimated_states):
            suffix = '' if len(starts) == 1 else f'[{k}]'
            names += [n + suffix for n in e]
        return cls(np.array(p_start, dtype=float), np.array([model.index(n) for n in free], dtype=int),
                   tuple(np.array(s, dtype=float) for s in starts), slots, tuple(names))

    @property
    def size(self) -> int:
        return len(self.names)

    @property
    def n_model(self) -> int:
        return int(self.model_index.size)

    def pack(self, p: np.ndarray | None = None, starts: Sequence[np.ndarray] | None = None) -> np.ndarray:
        """theta from full parameters and starting states (default: the layout's own)."""
        p = self.p_start if p is None else p
        starts = self.starts if starts is None else starts
        return np.concatenate([p[self.model_index], *[np.asarray(s)[list(sl)] for s, sl in zip(starts, self.state_slots)]])

    def unpack(self, theta: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
        """(full parameter vector, starting state per record) at ``theta``."""
        p = self.p_start.copy()
        p[self.model_index] = theta[: self.n_model]
        x0s, pos = [], self.n_model
        for s, sl in zip(self.starts, self.state_slots):
            x = s.copy()
            x[list(sl)] = theta[pos : pos + len(sl)]
            pos += len(sl)
            x0s.append(x)
        return p, x0s

    def state_std(self, std_theta: np.ndarray) -> list[np.ndarray]:
        """Per record, the four starting states' standard errors (0 where not estimated)."""
        out, pos = [], self.n_model
        for sl in self.state_slots:
            s = np.zeros(4)
            s[list(sl)] = std_theta[pos : pos + len(sl)]
            pos += len(sl)
            out.append(s)
        return out


@dataclass
class Evaluation:
    """Weighted residuals (n_cells,), their Jacobian (n_cells, n_theta) or None, and the trajectories."""

    residuals: np.ndarray
    jacobian: np.ndarray | None
    trajectories: list[Trajectory]

    @property
    def cost(self) -> float:
        return float(self.residuals @ self.residuals)


class OutputErrorProblem:
    """Residuals of a model against records, as a function of the estimated vector.

    Parameters
    ----------
    model : PitchPlaneModel
    records : sequence of Record
    layout : ParameterLayout
    weights : (w_pitch, w_depth)
        Diagonal of A in Eq. (8), per rad^2 and per m^2.
    max_step, hold : as :func:`~vehicle_sysid.core.simulation.simulate`.
    physical_only : bool
        Reject parameter sets whose mass matrix is not positive definite.
    prior : GaussianPrior, optional
        Prior knowledge of some model parameters: adds the residual rows
        ``R (c - mean)``, ``R^T R`` its information (unit variance: the weights must be
        1 / noise variance for the two kinds of rows to be in the same units).
    """

    #: output_of_cell's label of a prior row
    PRIOR_ROW = 2

    def __init__(self, model: PitchPlaneModel, records: Sequence[Record], layout: ParameterLayout,
                 weights: tuple[float, float], max_step: float, hold: str, physical_only: bool = True,
                 prior: GaussianPrior | None = None, simulation_counter: list[int] | None = None) -> None:
        self.model, self.records, self.layout = model, list(records), layout
        #: U(t) / U per row of each record with a measured speed (None: the vehicle's U)
        self._speed_ratios = [None if r.speed is None else r.speed / model.vehicle.speed for r in self.records]
        #: shared with the other problems of one fit, so that it can count all its simulations
        self.simulation_counter = simulation_counter if simulation_counter is not None else [0]
        self.prior = prior
        if prior is not None:
            missing = [n for n in prior.names if n not in layout.names[: layout.n_model]]
            if missing:
                msg = f'prior on {", ".join(missing)}, which are not estimated'
                raise ModelError(msg)
            self._prior_index = np.array([layout.names.index(n) for n in prior.names], dtype=int)
            self._prior_mean, self._prior_root = prior.mean, prior.root()
        else:
            self._prior_index, self._prior_mean, self._prior_root = np.zeros(0, int), np.zeros(0), np.zeros((0, 0))
        self.max_step, self.hold, self.physical_only = max_step, hold, physical_only
        self.sqrt_w = np.sqrt(np.asarray(weights, dtype=float))
        self._measured = [r.measurements for r in self.records]  # (N, 2) each; a property that stacks
        self.masks = [np.isfinite(m) for m in self._measured]
        self.n_cells = int(sum(m.sum() for m in self.masks))
        if self.n_cells <= layout.size:
            msg = f'{self.n_cells} measured values for {layout.size} free parameters: need more samples than parameters'
            raise DataError(msg)
        #: which output (0 pitch, 1 depth, PRIOR_ROW a prior) each residual row belongs to
        self.output_of_cell = np.concatenate([*[np.nonzero(m)[1] for m in self.masks],
                                              np.full(self._prior_root.shape[0], self.PRIOR_ROW)])
        # per record, the measured cells as (row, output) pairs flattened, their weights, and
        # the sensitivity columns its Jacobian block takes (the model's, then its starting
        # states'): one gather per record instead of two boolean-mask selections
        self._cells = [np.flatnonzero(m.ravel()) for m in self.masks]
        self._cell_weights = [np.tile(self.sqrt_w, m.shape[0])[c][:, None] for m, c in zip(self.masks, self._cells)]
        n_p = model.n_parameters
        self._sensitivity_columns = [np.concatenate([layout.model_index, [n_p + k for k in slots]]).astype(int)
                                     for slots in layout.state_slots]
        # commands before a record's first row (a segment of a longer log), for a delay ...
        self._histories = [None if r.command_history is None else InputSignal(*r.command_history, hold=hold) for r in self.records]
        # ... and up to its first row, for a servo's starting angle
        self._before = [None if h is None else (h.times[h.times <= r.time[0]], h.values[h.times <= r.time[0]])
                        for h, r in zip(self._histories, self.records)]
        #: weighted sum of squared measurements: residuals below 1e-12 of it are round-off
        self.data_energy = float(sum(np.sum((np.nan_to_num(r.measurements) * self.sqrt_w) ** 2) for r in self.records))
        # The last trial's trajectories with their stage states: when a step rule accepts
        # the trial, its Jacobian is computed from them without integrating the states again.
        self._last_theta: np.ndarray | None = None
        self._last_trajectories: list[Trajectory] = []
        self._last_starts: tuple[np.ndarray, list] | None = None  # theta, its full starting states
        # the records' grids concatenated (built at the first evaluation the segment loops take)
        self._segment_grid: SegmentGrid | None = None
        self._last_segment_states: tuple[np.ndarray, np.ndarray] | None = None

    def column_blocks(self) -> list[tuple[int, int, int, int]]:
        """Per record with estimated starting states: its residual rows and those states'
        columns, ``(row_start, row_stop, col_start, col_stop)`` (they touch no other rows)."""
        blocks, row, col = [], 0, self.layout.n_model
        for mask, slots in zip(self.masks, self.layout.state_slots):
            rows = int(mask.sum())
            if slots:
                blocks.append((row, row + rows, col, col + len(slots)))
            row, col = row + rows, col + len(slots)
        return blocks

    @property
    def dof(self) -> int:
        """Measured cells plus prior rows, minus estimated numbers."""
        return self.n_cells + self._prior_root.shape[0] - self.layout.size

    def physical_margin(self, theta: np.ndarray, gradient: bool = False) -> tuple[float, np.ndarray | None]:
        """The model's :meth:`~vehicle_sysid.core.model.PitchPlaneModel.physical_margin` at
        ``theta`` and (``gradient``) its gradient in ``theta`` (central differences: the
        margin is a polynomial of the inertia coefficients and costs no simulation), for a
        step rule to keep its steps inside the physical set."""
        model, layout = self.model, self.layout
        margin = model.physical_margin(layout.unpack(theta)[0])
        if not gradient:
            return margin, None
        slope = np.zeros(theta.size)
        for j in range(layout.n_model):
            h = 1e-6 * max(abs(theta[j]), 1e-3)
            up, down = theta.copy(), theta.copy()
            up[j] += h
            down[j] -= h
            slope[j] = (model.physical_margin(layout.unpack(up)[0]) - model.physical_margin(layout.unpack(down)[0])) / (2 * h)
        return margin, slope

    def evaluate(self, theta: np.ndarray, jacobian: bool = False) -> Evaluation:
        """Residuals (and Jacobian) at ``theta``.

        Raises
        ------
        SimulationDiverged
            The simulation leaves the model's domain (:class:`Unphysical` for a mass
            matrix no vehicle has); a step rule treats it as a rejected trial.
        """
        model, layout = self.model, self.layout
        p, x0s = layout.unpack(theta)
        if self.physical_only:
            why = model.physical_violation(p)
            if why is not None:
                raise Unphysical(why)
        # full starting states (a servo settled by the command history) and their d / d p
        if model.n_states == 4:  # no servo: the base states, whatever p
            full_starts = [(x0, None) for x0 in x0s]
        elif self._last_starts is not None and np.array_equal(self._last_starts[0], theta):
            full_starts = self._last_starts[1]  # a trial point's Jacobian: its servo settled already
        else:
            full_starts = [model.initial_state_with_sensitivity(x0, float(rec.elevator[0]), before, p)
                           for rec, x0, before in zip(self.records, x0s, self._before)]
            full_starts = [(x0, d if d.any() else None) for x0, d in full_starts]
            self._last_starts = (theta.copy(), full_starts)
        again = jacobian and self._last_theta is not None and np.array_equal(self._last_theta, theta)
        dyn = model.at(p)
        described = segment_model(model, dyn, self.records)
        if described is not None:
            trajs = self._simulate_segments(dyn, described, full_starts, jacobian, again)
        elif again:
            trajs = self._last_trajectories
        else:
            trajs = [self._simulate(rec, p, x0, history, ratio)
                     for rec, (x0, _), history, ratio in zip(self.records, full_starts, self._histories, self._speed_ratios)]
        if jacobian and described is None:
            trajs = with_sensitivities(model, trajs, initial_state_columns=[bool(sl) for sl in layout.state_slots],
                                       initial_sensitivities=[d for _, d in full_starts])
        elif not jacobian:
            self._last_theta, self._last_trajectories = theta.copy(), trajs
            if described is None:
                self._last_segment_states = None  # (kept by the segment loops for this theta)
        residuals = np.concatenate([*[((tr.outputs - measured) * self.sqrt_w)[mask]
                                      for measured, tr, mask in zip(self._measured, trajs, self.masks)],
                                    self._prior_root @ (theta[self._prior_index] - self._prior_mean)])
        return Evaluation(residuals, self._jacobian(trajs) if jacobian else None, trajs)

    def _simulate_segments(self, dyn: ModelAtParameters, described: tuple, full_starts: list, jacobian: bool,
                           again: bool) -> list[Trajectory]:
        """Every record in one call of the kernel's segment loops (:mod:`.segments`); the
        stage states of the last trial are kept for its Jacobian, as the trajectories are."""
        if self._segment_grid is None:
            self._segment_grid = SegmentGrid.build(self.records, self.max_step, self.hold)
        grid = self._segment_grid
        if again and self._last_segment_states is not None:
            states, stages = self._last_segment_states
        else:
            states, stages = segment_states(self.model, dyn, described, grid, [x0 for x0, _ in full_starts], self.simulation_counter)
        outputs = self.model.outputs(states, dyn.p)
        sens = (segment_output_sensitivities(self.model, dyn, described, grid, stages, [d for _, d in full_starts])
                if jacobian else None)
        if not jacobian:
            self._last_segment_states = (states, stages)
        trajs = []
        for g, times in enumerate(grid.times):
            rows = grid.rows(g)
            trajs.append(Trajectory(times, states[rows], outputs[rows], None if sens is None else sens[rows]))
        return trajs

    def _simulate(self, rec: Record, p: np.ndarray, x0: np.ndarray, history: InputSignal | None,
                  speed_ratio: np.ndarray | None) -> Trajectory:
        self.simulation_counter[0] += 1
        return simulate(self.model, p, rec.time, rec.elevator, x0, max_step=self.max_step, hold=self.hold,
                        command_history=history, keep_stages=True, speed_ratio=speed_ratio)

    def _jacobian(self, trajs: Sequence[Trajectory]) -> np.ndarray:
        layout = self.layout
        n_model, pos = layout.n_model, layout.n_model
        blocks = []
        for tr, cells, weights, columns in zip(trajs, self._cells, self._cell_weights, self._sensitivity_columns):
            sens = tr.output_sensitivities
            taken = sens.reshape(-1, sens.shape[2])[cells][:, columns] * weights
            block = np.zeros((cells.size, layout.size))
            block[:, :n_model] = taken[:, :n_model]
            n_states = columns.size - n_model
            if n_states:
                block[:, pos:pos + n_states] = taken[:, n_model:]
                pos += n_states
            blocks.append(block)
        prior_rows = np.zeros((self._prior_root.shape[0], layout.size))
        prior_rows[:, self._prior_index] = self._prior_root
        return np.concatenate([*blocks, prior_rows])


def check_initial(model: PitchPlaneModel, initial: Mapping[str, float] | np.ndarray | None) -> np.ndarray:
    """The full starting parameter vector from a mapping, an array or None (model defaults)."""
    if initial is None:
        p0 = model.parameter_vector()
    elif isinstance(initial, Mapping):
        p0 = model.parameter_vector(initial)
    else:
        p0 = np.array(initial, dtype=float)
        if p0.shape != (model.n_parameters,):
            msg = f'initial has {p0.size} values, model has {model.n_parameters} parameters'
            raise ModelError(msg)
    if not np.all(np.isfinite(p0)):
        msg = 'initial parameter values must be finite'
        raise ModelError(msg)
    return p0
