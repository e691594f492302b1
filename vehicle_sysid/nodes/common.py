"""Small helpers shared by the nodes: validated parameters, stamps, model loading."""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from typing import Any, Callable

from builtin_interfaces.msg import Time
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node

from ..core.coefficients import SEED_INITIAL, SEED_TRUE
from ..core.errors import SysidError
from ..core.model import PitchPlaneModel
from ..core.vehicle import SEED_TORPEDO, Vehicle

#: time given to DDS to deliver a node's closing log lines on /rosout before the node is destroyed
ROSOUT_GRACE_S = 0.5

Check = Callable[[Any], str | None]


class ParameterError(SysidError, ValueError):
    """A node parameter has a value the node cannot run with."""


def positive(value: Any) -> str | None:
    return None if isinstance(value, (int, float)) and math.isfinite(value) and value > 0 else 'must be a positive number'


def non_negative(value: Any) -> str | None:
    return None if isinstance(value, (int, float)) and math.isfinite(value) and value >= 0 else 'must be a number >= 0'


def one_of(*choices: str) -> Check:
    def check(value: Any) -> str | None:
        return None if value in choices else f'must be one of {", ".join(choices)}'
    return check


def declare(node: Node, name: str, default: Any, description: str, check: Check | None = None) -> Any:
    """Declare a parameter and return its value; ``ParameterError`` naming it if invalid."""
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException

    try:
        node.declare_parameter(name, default, ParameterDescriptor(description=description))
    except (InvalidParameterTypeException, InvalidParameterValueException) as err:
        msg = f'parameter {name}: expected a {type(default).__name__} like {default!r} ({err})'
        raise ParameterError(msg) from err
    value = node.get_parameter(name).value
    if check is not None:
        why = check(value)
        if why:
            msg = f'parameter {name} = {value!r} {why}'
            raise ParameterError(msg)
    return value


def reject_runtime_changes(node: Node, checks: dict[str, Check] | None = None, frozen: set[str] | None = None,
                           live: dict[str, Callable[[Any], None]] | None = None) -> None:
    """Validate parameter changes made while running; parameters read at start-up are frozen.

    ``live`` parameters may change while running: each is validated by its ``checks`` entry
    and then applied by its setter (only when every parameter of the request passed).
    ``frozen`` defaults to every other parameter declared so far except ``use_sim_time``
    (call this at the end of the node's constructor).
    """
    checks, live = checks or {}, live or {}
    if frozen is None:
        frozen = set(node.get_parameters_by_prefix('')) - {'use_sim_time'} - set(live)

    def on_set(params: list) -> SetParametersResult:
        for p in params:
            if p.name in frozen:
                return SetParametersResult(successful=False, reason=f'{p.name} is read at start-up; restart the node to change it')
            check = checks.get(p.name)
            why = check(p.value) if check else None
            if why:
                return SetParametersResult(successful=False, reason=f'{p.name} = {p.value!r} {why}')
        for p in params:
            if p.name in live:
                live[p.name](p.value)
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)


def to_time_msg(seconds: float) -> Time:
    sec = math.floor(seconds)
    nanosec = int(round((seconds - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return Time(sec=int(sec), nanosec=nanosec)


def from_time_msg(stamp: Any) -> float:
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def load_model(vehicle_file: str, coefficients: str, effects: list | tuple = ()) -> tuple[PitchPlaneModel, Any]:
    """Model and parameter vector from a vehicle file ('' = seed torpedo) and 'true'|'seed'|YAML."""
    vehicle: Vehicle = SEED_TORPEDO
    if vehicle_file:
        from ..io.yaml_file import read_vehicle

        vehicle = read_vehicle(vehicle_file)
    model = PitchPlaneModel(vehicle, effects)
    if coefficients == 'true':
        values = dict(SEED_TRUE)
    elif coefficients == 'seed':
        values = dict(SEED_INITIAL)
    else:
        from ..io.yaml_file import read_coefficients

        values = read_coefficients(coefficients, model.parameter_names)
    return model, model.parameter_vector(values)


def run_node(factory: Callable[..., Node], args: list[str] | None = None) -> int:
    """rclpy init, build the node, spin until shutdown; configuration errors are one log line.

    The node may offer three optional members, and nothing else is asked of it:
    ``finished`` (bool: stop spinning, e.g. a replay or a recording that has ended),
    ``close()`` (called once at the end: flush, log the account) and ``exit_code`` (int,
    the process's exit code; default 0, or 2 for a configuration error).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    # rclpy's own SIGINT handler shuts the context down at once, so a node's closing
    # account could only reach the console; here Ctrl-C and SIGTERM (ros2 launch) only ask
    # the node to stop, and the context goes down after close() has logged to /rosout
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    code = 0
    # one thread is enough: fits run elsewhere, and rclpy's multi-threaded executor costs a core
    executor = SingleThreadedExecutor()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    spinner = None
    try:
        node = factory()
        executor.add_node(node)
        # spin in a thread of its own; this one only watches for the node to finish
        def spin() -> None:
            try:
                while not stop.is_set() and rclpy.ok():
                    executor.spin_once(timeout_sec=0.05)
            except (KeyboardInterrupt, ExternalShutdownException):
                pass  # the context was shut down under the spin: a normal end, not an error
            except RuntimeError:
                # a callback still running when the context went down fails to publish
                # ("publisher's context is invalid", an RCLError): the same normal end;
                # with the context still up it is a real error
                if rclpy.ok():
                    raise

        spinner = threading.Thread(target=spin, daemon=True)
        spinner.start()
        while not stop.is_set() and rclpy.ok() and spinner.is_alive() and not getattr(node, 'finished', False):
            time.sleep(0.05)
    except SysidError as err:
        print(f'ERROR: {err}', file=sys.stderr, flush=True)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # a second Ctrl-C (or the launcher's SIGINT after the terminal's) must not cut the
        # shutdown short: the first one already asked for it
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        stop.set()
        if spinner is not None:
            spinner.join(timeout=5.0)  # a C++ abort awaits a process that exits mid-spin
        # with the context up, close() logs its account to /rosout as well; if something
        # else shut the context down, the node is destroyed first so that its logger does
        # not try /rosout ("Failed to publish log message to rosout")
        def take_down() -> None:
            executor.shutdown(timeout_sec=1.0)
            if node is not None:
                node.destroy_node()

        context_gone = not rclpy.ok()
        if context_gone:
            take_down()
        close = getattr(node, 'close', None)
        if close is not None:
            close()
        if not context_gone:
            time.sleep(ROSOUT_GRACE_S)  # let DDS deliver the closing lines before the node goes
            take_down()
        if rclpy.ok():
            rclpy.shutdown()
    return getattr(node, 'exit_code', code) if code == 0 else code
