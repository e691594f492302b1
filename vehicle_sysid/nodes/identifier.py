"""Identifier node: windows of live (or replayed) samples -> fitted coefficients.

Subscribes to the elevator and to pitch/depth (topic names and types are parameters:
our own messages or std_msgs/Float64, sensor_msgs/Imu, sensor_msgs/FluidPressure,
geometry_msgs/PoseStamped, nav_msgs/Odometry), keeps time-aligned windows
(core.windowing), fits each in a worker thread (core.online, warm-started) so the
subscription callbacks never wait for a fit, and publishes a
vehicle_sysid_msgs/CoefficientEstimate per window: the window's own fit on
``estimate_topic``, and the running estimate (every window so far, carried as an arrival
cost; its ``window_start`` is where its data begin) on ``running_estimate_topic`` with
transient-local durability, depth 1, so a late ``ros2 topic echo`` gets the latest at once.  Every estimate is also appended,
flushed, to ``estimates_file`` (JSON lines) when set.  With ``diagnose`` each window's
residual is also traced (core.diagnosis, in the same fitting process) and a
vehicle_sysid_msgs/Diagnosis is published on ``diagnosis_topic``.

With ``bag`` set it replays that rosbag2 directory or .mcap file instead of
subscribing, publishes one estimate per window, and exits.
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import queue
import signal
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure, Imu
from std_msgs.msg import Float64
from vehicle_sysid_msgs.msg import CoefficientEstimate, Diagnosis, ElevatorCommand, PitchDepth

from ..core import kernel
from ..core.coefficients import COEFFICIENT_NAMES
from ..core.effects import EFFECT_LIBRARY
from ..core.errors import SysidError
from ..core.identifiability import weak_direction_text
from ..core.online import CHANGE_P, WindowFitter
from ..core.windowing import SampleWindows, Window
from ..io import conversions
from ..io.json_number import json_number
from .common import ParameterError, declare, from_time_msg, load_model, non_negative, one_of, positive, reject_runtime_changes, run_node, to_time_msg

TYPES = {
    'vehicle_sysid_msgs/msg/ElevatorCommand': ElevatorCommand,
    'std_msgs/msg/Float64': Float64,
    'vehicle_sysid_msgs/msg/PitchDepth': PitchDepth,
    'sensor_msgs/msg/Imu': Imu,
    'sensor_msgs/msg/FluidPressure': FluidPressure,
    'geometry_msgs/msg/PoseStamped': PoseStamped,
    'nav_msgs/msg/Odometry': Odometry,
}
ELEVATOR_TYPES = ('vehicle_sysid_msgs/msg/ElevatorCommand', 'std_msgs/msg/Float64')
PITCH_TYPES = ('vehicle_sysid_msgs/msg/PitchDepth', 'sensor_msgs/msg/Imu', 'geometry_msgs/msg/PoseStamped', 'nav_msgs/msg/Odometry')
DEPTH_TYPES = ('vehicle_sysid_msgs/msg/PitchDepth', 'sensor_msgs/msg/FluidPressure', 'geometry_msgs/msg/PoseStamped', 'nav_msgs/msg/Odometry')


class IdentifierNode(Node):
    def __init__(self) -> None:
        super().__init__('identifier')
        d = lambda *a: declare(self, *a)  # noqa: E731
        self.topics = {
            'elevator': (d('elevator_topic', 'elevator_applied', 'elevator input topic'),
                         d('elevator_type', ELEVATOR_TYPES[0], 'elevator message type', one_of(*ELEVATOR_TYPES))),
            'pitch': (d('pitch_topic', 'pitch_depth', 'pitch input topic'),
                      d('pitch_type', PITCH_TYPES[0], 'pitch message type', one_of(*PITCH_TYPES))),
            'depth': (d('depth_topic', 'pitch_depth', 'depth input topic'),
                      d('depth_type', DEPTH_TYPES[0], 'depth message type', one_of(*DEPTH_TYPES))),
        }
        window = d('window', 5.0, 'window length (s)', positive)
        step = d('step', 1.0, 'time between window ends (s)', positive)
        min_samples = d('min_samples', 20, 'fewest pitch+depth measurements in a window', _positive_integer)
        max_gap = d('max_gap', 0.5, 'longest allowed silence inside a window (s)', positive)
        self.surface = d('surface_pressure', conversions.STANDARD_ATMOSPHERE_PA, 'pressure at the surface (Pa)', positive)
        self.density = d('water_density', conversions.STANDARD_SEA_WATER_DENSITY, 'water density (kg/m^3)', positive)
        init = d('init', 'seed', "starting coefficients: 'seed', 'true' or a YAML file")
        vehicle_file = d('vehicle_file', '', 'vehicle YAML ("" = seed torpedo)')
        free = d('free', [''], 'parameters to estimate (empty: all 10 coefficients)')
        max_iterations = d('max_iterations', 100, 'iterations per window', _positive_integer)
        self.estimate_topic = d('estimate_topic', 'coefficient_estimate', 'CoefficientEstimate output topic (each window alone)')
        self.running_topic = d('running_estimate_topic', 'running_estimate',
                               'CoefficientEstimate of all windows so far (transient local, depth 1)')
        priors_file = d('priors_file', '', 'YAML of priors NAME: {value: v, std: s} ("" = none)')
        horizon = d('running_horizon', 60.0, 'seconds of data the running estimate keeps (0 = all, whose refits grow '
                    'without bound): how it forgets', non_negative)
        self.bag = d('bag', '', 'replay this rosbag2 directory or .mcap file instead of subscribing, then exit')
        self.wait_subscribers = d('wait_for_subscribers', 0, 'in replay, wait for this many subscribers before publishing (max 10 s)', non_negative)
        estimates_file = d('estimates_file', '', 'append every estimate to this JSON-lines file')
        self.silence_timeout = d('silence_timeout', 2.0, 'wall seconds without any sample after which the buffer is flushed', positive)
        self.diagnose = d('diagnose', False, 'also diagnose each window\'s residual (Diagnosis on diagnosis_topic)',
                          lambda v: None if isinstance(v, bool) else 'must be true or false')
        self.diagnosis_topic = d('diagnosis_topic', 'diagnosis', 'Diagnosis output topic')
        candidates = d('diagnosis_candidates', [''], 'library effects to try (empty: all)',
                       lambda v: next((f'unknown effect {n!r}; the library has {", ".join(EFFECT_LIBRARY)}'
                                       for n in v if n and n not in EFFECT_LIBRARY), None))
        self.candidates = [n for n in candidates if n] or None
        try:
            self.windows = SampleWindows(window, step, min_samples, max_gap)
            model, p0 = load_model(vehicle_file, init)
            free_names = [n for n in free if n] or list(COEFFICIENT_NAMES)
            # a separate process fits, so this process's callbacks never wait for the GIL
            self.pool = ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context('spawn'), initializer=_lower_priority,
                                            initargs=(os.getpid(),))
            # the fitting process starts now and loads the compiled simulation, so that the
            # first window's fit does not wait for it; where it was never compiled it is
            # compiled in the background for the next start, and the fits take the NumPy
            # paths meanwhile (a live node never waits the ~15 s of compiling)
            self.pool.submit(kernel.warm, False)
            priors = {}
            if priors_file:
                from ..io.yaml_file import read_priors

                priors = read_priors(priors_file, model.parameter_names)
            self.fitter = WindowFitter(model, model.as_dict(p0), free=free_names, max_iterations=max_iterations, executor=self.pool,
                                       priors=priors, horizon=horizon or None)
            # start the fitting process now: the first window should not pay for its start-up
            self.pool.submit(_warm_up).result(timeout=60)
        except SysidError as err:
            raise ParameterError(str(err)) from err
        self.model = model
        self.pub = self.create_publisher(CoefficientEstimate, self.estimate_topic, 10)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_running = self.create_publisher(CoefficientEstimate, self.running_topic, latched)
        self.pub_diag = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self.pub_diagnosis = self.create_publisher(Diagnosis, self.diagnosis_topic, 10) if self.diagnose else None
        self.last_converged: bool | None = None
        self.last_fit_seconds = math.nan
        self.lock = threading.Lock()
        self.jobs: queue.Queue[Window | None] = queue.Queue(maxsize=1)
        self.published = 0
        self.skipped_windows: dict[str, int] = {}
        self.finished = False
        self.estimates_handle = _open_journal(estimates_file) if estimates_file else None
        self.journal_failures = 0  # estimates published but not written (full disk, I/O error)
        # window and step may change while running (the buffer is flushed); the rest is read once
        reject_runtime_changes(self, {'window': lambda v: _window_why(v, self.windows.step, 'window'),
                                      'step': lambda v: _window_why(self.windows.length, v, 'step')},
                               live={'window': lambda v: self._resize(float(v), self.windows.step),
                                     'step': lambda v: self._resize(self.windows.length, float(v))})
        if self.bag:
            self.worker = threading.Thread(target=self.replay, daemon=True)
            self.worker.start()
            return
        self.worker = threading.Thread(target=self.work, daemon=True)
        self.worker.start()
        group = MutuallyExclusiveCallbackGroup()
        subscribed: dict[tuple[str, str], list[str]] = {}
        for kind, (topic, msgtype) in self.topics.items():
            subscribed.setdefault((topic, msgtype), []).append(kind)
        for (topic, msgtype), kinds in subscribed.items():
            self.create_subscription(TYPES[msgtype], topic, lambda m, k=kinds, t=msgtype: self.on_message(m, t, k), 50, callback_group=group)
        self.last_receipt = time.monotonic()
        self.create_timer(0.5, self.watchdog, callback_group=group, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_timer(1.0, self.publish_diagnostics, callback_group=group, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.get_logger().info(f'identifying from {", ".join(f"{k}: {t} ({m})" for k, (t, m) in self.topics.items())}')

    def _resize(self, length: float, step: float) -> None:
        with self.lock:
            self.windows.resize(length, step)
        self.get_logger().info(f'window now {length:g} s, step {step:g} s: buffered samples flushed, windows restart')

    # ------------------------------------------------------------------ live input
    def on_message(self, msg: Any, msgtype: str, kinds: list[str]) -> None:
        if conversions.has_header(msgtype):
            stamp = from_time_msg(msg.header.stamp)
        else:
            stamp = self.get_clock().now().nanoseconds * 1e-9
            if stamp == 0.0:  # simulated time not received yet: such a stamp would be wrong
                with self.lock:
                    for kind in kinds:
                        self.windows.refuse(kind, 'no clock yet for a header-less message')
                return
        self.last_receipt = time.monotonic()
        with self.lock:
            for kind in kinds:
                value = conversions.extract(msgtype, msg, kind, self.surface, self.density)
                reason = self.windows.add(kind, stamp, value)
                if reason:
                    self.get_logger().debug(f'dropped a {kind} sample at {stamp:.3f} s: {reason}')
            self.dispatch()

    def dispatch(self) -> None:
        """Hand due windows to the worker; a window due while a fit runs is skipped and counted."""
        while self.windows.due():
            window = self.windows.cut()
            if window is None:
                break
            if not window.ok:
                self.publish(window, None, window.reason)
                continue
            try:
                self.jobs.put_nowait(window)
            except queue.Full:
                self.skipped_windows['fit still running'] = self.skipped_windows.get('fit still running', 0) + 1
                self.windows.mark_failed(window, 'window skipped, fit still running')

    def watchdog(self) -> None:
        if time.monotonic() - self.last_receipt > self.silence_timeout:
            with self.lock:
                if self.windows.buffered:
                    self.get_logger().warning(f'no samples for {self.silence_timeout:g} s: buffer flushed, a new window starts with the next sample')
                self.windows.break_epoch('input went silent')

    def publish_diagnostics(self) -> None:
        """Sample accounting and window outcomes on /diagnostics (diagnostic_msgs convention)."""
        with self.lock:
            account = self.windows.accounting()
        status = DiagnosticStatus(name='vehicle_sysid: identifier', hardware_id=self.get_fully_qualified_name())
        dropped = account['dropped']
        status.level = DiagnosticStatus.OK if self.last_converged in (None, True) and not self.skipped_windows else DiagnosticStatus.WARN
        status.message = (f"{account['received']} samples: {account['used']} used, {sum(dropped.values())} dropped, "
                          f"{account['buffered']} buffered; {self.published} estimates")
        values = {'received': account['received'], 'used': account['used'], 'buffered': account['buffered'],
                  'balanced': account['balanced'], 'estimates published': self.published,
                  'last estimate converged': self.last_converged}
        values.update({f'dropped: {k}': v for k, v in dropped.items()})
        values.update({f'windows skipped: {k}': v for k, v in self.skipped_windows.items()})
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(msg)

    def work(self) -> None:
        while True:
            window = self.jobs.get()
            if window is None:
                return
            try:
                self.fit_and_publish(window)
            except Exception as err:  # noqa: BLE001 - the worker must outlive any one window
                self.get_logger().error(f'window {window.start:.2f}-{window.end:.2f} s failed: {type(err).__name__}: {err}')

    def fit_and_publish(self, window: Window) -> None:
        started = time.monotonic()
        result, message = self.fitter.fit_own(window.record)
        self.last_fit_seconds = time.monotonic() - started
        with self.lock:
            if result is not None and result.converged:
                self.windows.mark_used(window)
            else:
                self.windows.mark_failed(window, 'not converged' if result is not None else message.split(':')[0][:60])
        # does the window agree with the running estimate so far? (a changed vehicle does not)
        agreement = self.fitter.agreement(result)
        contradicts = agreement is not None and agreement[0] < CHANGE_P
        if contradicts:
            message = (f'{message}; contradicts the running estimate so far (Wald {agreement[1]:.3g}, p {agreement[0]:.2g}): '
                       'the vehicle may have changed')
        # the window's own estimate first: the running refit (all windows so far) takes longer
        self.publish(window, result, message, agreement, contradicts)
        running, running_why = self.fitter.fit_running(window.record, result)
        msg = self.running_message(window, running, running_why)
        if msg is not None:
            self.append_to_file(msg, running=True)  # its own line, after its window's; kept before published
            self.pub_running.publish(msg)
            for warning in running.warnings:
                self.get_logger().warning(f'running estimate: {warning}')
        if self.pub_diagnosis is not None:
            summary, why = self.fitter.diagnose(window.record, self.candidates)
            self.publish_diagnosis(window, summary, why)

    # ------------------------------------------------------------------ replay
    def replay(self) -> None:
        from ..io.bag import read_bag_samples

        try:
            samples = read_bag_samples(self.bag, elevator_topic=self.topics['elevator'][0], pitch_topic=self.topics['pitch'][0],
                                       depth_topic=self.topics['depth'][0], surface_pressure=self.surface, water_density=self.density)
        except SysidError as err:
            self.get_logger().error(f'cannot replay: {err}')
            self.exit_code = 1
            self.finished = True
            return
        deadline = time.monotonic() + 10.0
        while self.pub.get_subscription_count() < self.wait_subscribers and time.monotonic() < deadline:
            time.sleep(0.05)
        events = sorted(
            [(t, k, v) for k, (ts, vs) in (('elevator', samples.elevator), ('pitch', samples.pitch), ('depth', samples.depth))
             for t, v in zip(ts, vs)], key=lambda e: (e[0], ('elevator', 'pitch', 'depth').index(e[1])))
        for t, kind, value in events:
            self.windows.add(kind, float(t), float(value))
            while self.windows.due():
                window = self.windows.cut()
                if window is None:  # the next window with data has not ended yet
                    break
                if window.ok:
                    self.fit_and_publish(window)
                else:
                    self.publish(window, None, window.reason)
        self.get_logger().info(f'replayed {self.bag}: {self.published} estimates')
        time.sleep(0.5)  # let the last estimates leave before exiting
        self.finished = True

    # ------------------------------------------------------------------ output
    def estimate_message(self, start: float, end: float, samples: int, result: Any, message: str) -> CoefficientEstimate:
        msg = CoefficientEstimate()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.model = f'pitch_plane/{self.model.parametrisation}'
        msg.window_start = to_time_msg(start)
        msg.window_end = to_time_msg(end)
        msg.samples_used = int(samples)
        msg.message = message
        if result is not None:
            msg.names = list(result.parameter_names)
            msg.values = [float(v) for v in result.values]
            msg.standard_errors = [float(s) for s in result.std]
            msg.cost_initial, msg.cost = float(result.cost_initial), float(result.cost)
            msg.iterations = int(result.iterations)
            msg.converged = bool(result.converged)
            msg.fit_percent_pitch = float(result.fit_percent['pitch'])
            msg.fit_percent_depth = float(result.fit_percent['depth'])
        else:
            msg.converged = False
            msg.cost_initial = msg.cost = math.nan
            msg.fit_percent_pitch = msg.fit_percent_depth = math.nan
        return msg

    def running_message(self, window: Window, running: Any, message: str) -> CoefficientEstimate | None:
        """The running estimate of a converged running fit (None otherwise: the last one stands)."""
        if running is None or not running.converged:
            return None
        since = self.fitter.running.since
        samples = sum(w.n_measurements for w in self.fitter.running.windows)
        weak = weak_direction_text(running, self.fitter.model.parameter_names)
        return self.estimate_message(window.start if since is None else since, window.end, samples, running,
                                     f'{message}; {weak}' if weak else message)

    def publish(self, window: Window, result: Any, message: str, agreement: tuple[float, float] | None = None,
                contradicts: bool = False) -> None:
        msg = self.estimate_message(window.start, window.end, window.samples, result, message)
        # kept before it is published: killed in between, a subscriber has seen nothing the
        # file lacks (tests/nodes/test_nothing_lost.py caught the other order, once in a CI run)
        self.append_to_file(msg, agreement=agreement)
        self.pub.publish(msg)
        self.published += 1
        self.last_converged = bool(msg.converged)
        text = f'window {window.start:.2f}-{window.end:.2f} s: {"converged" if msg.converged else "not converged"} ({message}), cost {msg.cost:.3g}'
        if msg.converged and not contradicts:
            self.get_logger().info(text)
        else:
            self.get_logger().warning(text)

    def publish_diagnosis(self, window: Window, summary: dict | None, why: str) -> None:
        msg = Diagnosis()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.window_start = to_time_msg(window.start)
        msg.window_end = to_time_msg(window.end)
        if summary is None:
            msg.verdict, msg.message = 'failed', why
            nan = math.nan
            msg.cost_before = msg.cost_after = msg.rms_pitch_before = msg.rms_pitch_after = nan
            msg.rms_depth_before = msg.rms_depth_after = nan
            msg.whiteness_p_pitch_before = msg.whiteness_p_pitch_after = msg.whiteness_p_depth_before = msg.whiteness_p_depth_after = nan
        else:
            msg.verdict = summary['verdict']
            msg.effects = list(summary['effects'])
            msg.parameter_names = list(summary['parameters'])
            msg.parameter_values = [v for v, _ in summary['parameters'].values()]
            msg.parameter_standard_errors = [s for _, s in summary['parameters'].values()]
            msg.cost_before, msg.cost_after = summary['cost_before'], summary['cost_after']
            msg.rms_pitch_before, msg.rms_pitch_after = summary['rms_before']['pitch'], summary['rms_after']['pitch']
            msg.rms_depth_before, msg.rms_depth_after = summary['rms_before']['depth'], summary['rms_after']['depth']
            msg.whiteness_p_pitch_before = summary['whiteness_p_before']['pitch']
            msg.whiteness_p_pitch_after = summary['whiteness_p_after']['pitch']
            msg.whiteness_p_depth_before = summary['whiteness_p_before']['depth']
            msg.whiteness_p_depth_after = summary['whiteness_p_after']['depth']
            msg.candidate_names = [c[0] for c in summary['candidates']]
            msg.candidate_statistics = [c[1] for c in summary['candidates']]
            msg.candidate_p_values = [c[2] for c in summary['candidates']]
        self.pub_diagnosis.publish(msg)
        effects = f' ({", ".join(msg.effects)})' if msg.effects else ''
        self.get_logger().info(f'window {window.start:.2f}-{window.end:.2f} s diagnosis: {msg.verdict}{effects} {msg.message}')

    def append_to_file(self, msg: CoefficientEstimate, running: bool = False, agreement: tuple[float, float] | None = None) -> None:
        if self.estimates_handle is None:
            return
        doc = {
            'window_start': from_time_msg(msg.window_start), 'window_end': from_time_msg(msg.window_end),
            'converged': msg.converged, 'message': msg.message, 'cost': json_number(msg.cost),
            'iterations': msg.iterations, 'samples_used': msg.samples_used,
            'fit_seconds': json_number(self.last_fit_seconds) if msg.names else None,
            'coefficients': {n: {'value': json_number(v), 'std': json_number(s)} for n, v, s in zip(msg.names, msg.values, msg.standard_errors)},
        }
        if running:
            doc['running'] = True
        if agreement is not None:
            doc['agreement_p'], doc['agreement_statistic'] = json_number(agreement[0]), json_number(agreement[1])
        try:
            self.estimates_handle.write(json.dumps(doc) + '\n')
            self.estimates_handle.flush()
            os.fsync(self.estimates_handle.fileno())  # on disk before it is published: an estimate published is kept
        except OSError as err:
            self.journal_failures += 1
            if self.journal_failures == 1:
                self.get_logger().error(f'estimates_file: cannot write ({err.strerror or err}): estimates are published '
                                        'but not kept; counted at shutdown')
            if self.bag:
                self.exit_code = 1

    def close(self) -> None:
        with self.lock:
            self.windows.flush()
            account = self.windows.accounting()
        if not self.bag:
            try:
                self.jobs.put_nowait(None)  # stop the worker when it is idle; it is a daemon otherwise
            except queue.Full:
                pass
        self.get_logger().info(f'samples: {account}; windows skipped: {self.skipped_windows or "none"}')
        if self.estimates_handle is not None:
            if self.journal_failures:
                self.get_logger().error(f'estimates_file: {self.journal_failures} estimates published but not written')
            try:
                self.estimates_handle.close()
            except OSError:
                pass  # the failure was counted when writing
        self.pool.shutdown(wait=False, cancel_futures=True)
        # a fit still running is abandoned: its process goes now, not at interpreter exit
        for child in multiprocessing.active_children():
            child.terminate()
            child.join(timeout=2.0)


def _open_journal(path: str):
    """The estimates file opened for appending; ParameterError naming it when it cannot be."""
    try:
        return open(path, 'a', encoding='utf-8')  # noqa: SIM115 - kept open for the node's life
    except OSError as err:
        raise ParameterError(f'parameter estimates_file = {path!r}: cannot open it for appending '
                             f'({err.strerror or err})') from None


def _warm_up() -> bool:
    """Imports the core in the fitting process."""
    import vehicle_sysid.core.estimation  # noqa: F401

    return True


def _window_why(length: object, step: object, which: str) -> str | None:
    """Why a window length / step pair cannot be used (None: it can); ``which`` is the one being set."""
    value = length if which == 'window' else step
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        return 'must be a positive number of seconds'
    if step > length:
        return f'would make the step ({step:g} s) longer than the window ({length:g} s)'
    return None


def _positive_integer(value: object) -> str | None:
    return None if isinstance(value, int) and value >= 1 else 'must be an integer >= 1'


def _lower_priority(node_pid: int) -> None:
    """Fits yield the CPU to the vehicle's control loop; Ctrl-C is the node's to handle
    (the terminal sends it to the whole process group), not the fitting process's; and the
    fitting process ends when the node is gone, however it went (kill -9 included)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        os.nice(10)
    except OSError:
        pass
    # the node's pid comes from the node: read here, a node killed while this process
    # starts would already be replaced by init
    threading.Thread(target=_exit_with_parent, args=(node_pid,), daemon=True, name='exit-with-parent').start()


def _exit_with_parent(parent: int, period: float = 0.5) -> None:
    """Poll the parent: an orphan is re-parented (its parent id changes), then exit at once.

    (prctl's PR_SET_PDEATHSIG would fire when the *thread* that spawned the process
    ends, which in a process pool is not the node's lifetime.)
    """
    while os.getppid() == parent:
        time.sleep(period)
    os._exit(0)  # nothing to save: the node that wanted the fit is gone


def main(args: list[str] | None = None) -> int:
    return run_node(IdentifierNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
