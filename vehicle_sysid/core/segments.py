"""All segments of a log simulated in one compiled call.

A multiple-shooting fit simulates every segment of its records at one parameter point,
then (when the step rule accepts it) their sensitivities.  Simulated one by one
(:func:`~vehicle_sysid.core.simulation.simulate`), each segment pays the Python around
its loop: argument checks, the grid lookup, the stage commands, the trajectory's
bookkeeping; a 2-minute log's diagnosis simulates some 15 000 segments.  Here the grids
and stage commands of a problem's records are concatenated once (:class:`SegmentGrid`:
they do not depend on the parameters) and each evaluation is one call of the kernel's
segment loops (``kernel.segments_states``, ``kernel.segments_sensitivities``), which run
the single-segment loops segment after segment: the same numbers, to the bit.

It applies when the loops are compiled and the model is the base model or has only the
library's forces and servo, at the vehicle's constant speed, with the logged command
(no delay).  Otherwise :func:`segment_model` says None and the caller simulates record by
record.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from . import kernel
from .model import ModelAtParameters, PitchPlaneModel
from .record import Record
from .simulation import DEFAULT_STATE_LIMITS, _check_limits, _check_loop_result, _grid, _initial_sensitivity, _output_sensitivities_of_states

__all__ = ['SegmentGrid', 'segment_model', 'segment_states', 'segment_output_sensitivities']


@dataclass(frozen=True)
class SegmentGrid:
    """The RK4 grids of several records, concatenated (the kernel's segment layout).

    Attributes
    ----------
    times : tuple of ndarray
        Each record's row times (s).
    h_step, t_step : ndarray (n_steps,)
        Step sizes and start times (s) of every segment's steps, one segment after another.
    stage_t : ndarray (n_steps, 4)
        The four stage times (s) of each step.
    u_stage : ndarray (n_steps, 3)
        The logged command (rad) at each step's start, middle and end, held as ``hold`` says.
    row_end : ndarray of int (n_rows - n_seg,)
        Per segment, the step count at each of its rows after the first.
    first_step, first_row : ndarray of int (n_seg + 1,)
        Where each segment's steps and rows begin.
    """

    times: tuple[np.ndarray, ...]
    h_step: np.ndarray
    t_step: np.ndarray
    stage_t: np.ndarray
    u_stage: np.ndarray
    row_end: np.ndarray
    first_step: np.ndarray
    first_row: np.ndarray

    @classmethod
    def build(cls, records: Sequence[Record], max_step: float, hold: str) -> 'SegmentGrid':
        """The grids of ``records`` as :func:`~vehicle_sysid.core.simulation.simulate` makes them."""
        grids = [_grid(np.asarray(r.time, dtype=float), max_step) for r in records]
        steps = [g.h_step.size for g in grids]
        rows = [r.time.size for r in records]
        return cls(tuple(np.asarray(r.time, dtype=float) for r in records),
                   np.concatenate([g.h_step for g in grids]), np.concatenate([g.t_step for g in grids]),
                   np.concatenate([g.stage_t for g in grids]),
                   np.concatenate([g.held(np.asarray(r.elevator, dtype=float), hold == 'linear') for g, r in zip(grids, records)]),
                   np.concatenate([g.row_end for g in grids]).astype(np.int64),
                   np.concatenate([[0], np.cumsum(steps)]).astype(np.int64), np.concatenate([[0], np.cumsum(rows)]).astype(np.int64))

    @property
    def n_segments(self) -> int:
        return len(self.times)

    def rows(self, g: int) -> slice:
        """Segment ``g``'s rows in the concatenated results."""
        return slice(int(self.first_row[g]), int(self.first_row[g + 1]))


def segment_model(model: PitchPlaneModel, dyn: ModelAtParameters, records: Sequence[Record]) -> tuple | None:
    """The kernel's description of ``dyn`` when the segment loops apply: ``(None,)`` for the
    base model, ``(effect codes,)`` for the library's forces and servo; None otherwise
    (a delay, a measured speed, an effect outside the library, more than five states, or
    the loops not in use yet: in the mode ``auto`` the per-segment simulations count the
    work that decides it, as they always did)."""
    if dyn.reshapes_command or model.n_states > 5 or any(r.speed is not None for r in records):
        return None
    if dyn.base_dynamics_with_fin_offset is not None and model.n_states == 4:
        effects = None
    else:
        effects = dyn.kernel_effects[1]
        if effects is None:
            return None
    if not kernel.compiled():
        return None
    return (effects,)


def segment_states(model: PitchPlaneModel, dyn: ModelAtParameters, described: tuple, grid: SegmentGrid,
                   x0s: Sequence[np.ndarray], counter: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """States at every segment's rows (n_rows, n_states) and the stage states the
    sensitivities need, from the full starting states ``x0s``; ``counter[0]`` counts the
    segments simulated (up to the one that diverged, as one at a time would).

    Raises
    ------
    SimulationDiverged
        As :func:`~vehicle_sysid.core.simulation.simulate` for the first segment (in
        order) that starts or goes beyond the state limits.
    """
    (effects,) = described
    lim, names, n_x = DEFAULT_STATE_LIMITS, model.state_names, model.n_states
    limits = (lim['chi'], lim['theta'], lim['q'])
    if effects is None:
        states, stages, bad_segment, bad_row = kernel.segments_states(
            dyn.kernel_constants, None, 0.0, grid.h_step, grid.t_step, grid.u_stage + dyn.base_dynamics_with_fin_offset,
            np.array(x0s, dtype=float), grid.row_end, grid.first_step, grid.first_row, limits, True)
    else:
        starts = np.zeros((len(x0s), 5))
        starts[:, :n_x] = x0s
        states, stages, bad_segment, bad_row = kernel.segments_states(
            dyn.kernel_constants, effects, dyn.fin_offset, grid.h_step, grid.t_step, grid.u_stage, starts, grid.row_end,
            grid.first_step, grid.first_row, limits, True)
        states, stages = states[:, :n_x], stages[:, :, :n_x]
    # the checks the segments would have raised one at a time, in their order
    last = grid.n_segments if bad_segment < 0 else bad_segment + 1
    for g in range(last):
        counter[0] += 1
        _check_limits(np.asarray(x0s[g], dtype=float), float(grid.times[g][0]), lim, names)
    if bad_segment >= 0:
        _check_loop_result(states[grid.rows(bad_segment)], bad_row, grid.times[bad_segment], lim, names)
    return states, stages


def segment_output_sensitivities(model: PitchPlaneModel, dyn: ModelAtParameters, described: tuple, grid: SegmentGrid,
                                 stages: np.ndarray, initial_sensitivities: Sequence[np.ndarray | None]) -> np.ndarray:
    """d outputs / d (parameters, the four base initial states) at every segment's rows,
    (n_rows, 2, n_parameters + 4), from :func:`segment_states`' stage states;
    ``initial_sensitivities`` per segment: d x0 / d p (n_states, n_parameters) or None."""
    (effects,) = described
    n_p = model.n_parameters
    s0s = np.array([_initial_sensitivity(model.n_states, n_p, True, start) for start in initial_sensitivities])
    eq17 = model.parametrisation == 'eq17'
    if effects is None:
        _, d_offset = model.output_offset(dyn.p)
        sens = kernel.segments_sensitivities(dyn.kernel_constants, eq17, None, np.zeros(0, np.int64), 0,
                                             dyn.base_dynamics_with_fin_offset, dyn.fin_offset_derivative,
                                             np.ascontiguousarray(stages), grid.stage_t, grid.u_stage, grid.h_step,
                                             grid.row_end, grid.first_step, grid.first_row, s0s, model.vehicle.length)
        if d_offset.any():
            sens[:, :, :n_p] += d_offset
        return sens
    force_slots, servo_slot = dyn.effect_slots
    state_sens = kernel.segments_sensitivities(dyn.kernel_constants, eq17, effects, np.array(force_slots, dtype=np.int64),
                                               0 if servo_slot is None else servo_slot, dyn.fin_offset,
                                               dyn.fin_offset_derivative, np.ascontiguousarray(stages), grid.stage_t,
                                               grid.u_stage, grid.h_step, grid.row_end, grid.first_step, grid.first_row, s0s,
                                               model.vehicle.length)
    return _output_sensitivities_of_states(model, dyn.p, [state_sens])[0]
