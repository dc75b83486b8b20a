#!/usr/bin/env python3
"""
Host several nodes of the graph in one process, spun by one executor (``--compose``).

Usage (the launchers build this; each ``--node`` segment is exactly the ``--ros-args`` part of
that node's own command line, docs/helpers/GRAPH.md "Command lines"; one line here)::

    compose_host.py [--executor lean|single]
        --node mpc_controller --ros-args -r __ns:=/uav1 -r __node:=mpc_controller
            --params-file config/mpc_controller.yaml --params-file <run>/params.yaml
        --node tactic_decision --ros-args -r __ns:=/uav1 -r __node:=tactic_decision ...

A kind is one of ``sim``, ``mpc_controller``, ``tactic_decision``, ``recorder`` (a
qball_driver keeps a process of its own: it owns sockets and a start step of its own). Every
node is built with its own arguments and ``use_global_arguments=False``, so its namespace,
name and parameter files resolve exactly as in a process of its own. A node whose
construction fails prints the same message as its own executable and the host exits with
that executable's status (nothing is spun). SIGINT and SIGTERM stop the host cleanly (a hosted
recorder closes its bag). A host with the sim spins until the end of the mission, lingers like
the sim's executable (so that the last tick reaches every node) and exits 0.
"""

import dataclasses
import importlib
from pathlib import Path
import signal
import sys
import time
from typing import Any, Callable

from rclpy.exceptions import InvalidHandle
from rclpy.executors import SingleThreadedExecutor
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.subscription import Subscription
from rclpy.timer import Timer

__all__ = ['HostedNode', 'KINDS', 'LeanExecutor', 'NodeKind', 'main', 'make_executor',
           'parse_host_args']


@dataclasses.dataclass(frozen=True)
class NodeKind:
    """Where a node class lives and how its executable reports a bad configuration."""

    module: str
    cls: str
    errors: Callable[[], tuple[type[BaseException], ...]]
    """The exception types its main() reports as a configuration error."""
    message: str
    """``{exc}`` is replaced by the exception."""
    status: int
    """Exit status of its main() on a configuration error."""


def _mpc_errors() -> tuple[type[BaseException], ...]:
    from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
    from uav_tactics_control.scenario import ScenarioError
    return (ScenarioError, ValueError, FileNotFoundError, InvalidParameterTypeException,
            InvalidParameterValueException)


def _decision_errors() -> tuple[type[BaseException], ...]:
    from rclpy.exceptions import ParameterException
    return (ValueError, ParameterException)


def _sim_errors() -> tuple[type[BaseException], ...]:
    from qball_driver.sim_core import SimError
    from rclpy.exceptions import ParameterException
    from uav_tactics_control.scenario import ScenarioError
    return (ScenarioError, SimError, ValueError, FileNotFoundError, ParameterException)


def _recorder_errors() -> tuple[type[BaseException], ...]:
    return (ValueError,)


KINDS: dict[str, NodeKind] = {
    'sim': NodeKind('qball_driver.sim_node', 'SimNode', _sim_errors,
                    'sim: invalid configuration: {exc}', 2),
    'mpc_controller': NodeKind('uav_tactics_control.mpc_node', 'MpcControllerNode', _mpc_errors,
                               'mpc_controller: {exc}', 2),
    'tactic_decision': NodeKind('uav_tactics_decision.decision_node', 'TacticDecisionNode',
                                _decision_errors, 'tactic_decision: {exc}', 2),
    'recorder': NodeKind('uav_tactics_tools.recorder_node', 'RecorderNode', _recorder_errors,
                         'recorder: error: {exc}', 2),
}
EXECUTORS = ('lean', 'single')


class LeanExecutor(SingleThreadedExecutor):
    """
    A single-threaded executor whose hot path skips rclpy's per-wait Python bookkeeping.

    rclpy's executor rebuilds its wait set in Python from every entity of every node on each
    wait (with the parameter services and QoS event handlers, ~190 entities for the seven nodes
    of paper_sim) and wraps each callback in a Task: in one process that cost more than the
    nodes' own work. Here subscriptions, timers and guard conditions are waited on in a wait set
    of their own (the pattern of the sim's run()); every ready one is taken and its callback
    called at once, in the order subscriptions, timers, guard conditions. Services, clients and
    waitables (QoS events) go through the base executor, one callback every
    ``service_period_s``. Callbacks must be plain functions (ours are; a coroutine callback is
    not awaited). Single-threaded: every callback of every node runs in this thread.

    Parameters
    ----------
    context
        The rclpy context.
    service_period_s
        Wall time between passes of the base executor [s].

    """

    def __init__(self, *, context: Any = None, service_period_s: float = 0.2) -> None:
        super().__init__(context=context)
        self._service_ns = int(service_period_s * 1e9)
        self._next_service = 0
        self._wait_set: Any = None
        self._sizes = (-1, -1, -1)

    def can_execute(self, entity: Any) -> bool:
        """Leave subscriptions, timers and guard conditions to the lean wait set."""
        if isinstance(entity, (Subscription, Timer, GuardCondition)):
            return False
        return super().can_execute(entity)

    def spin_once(self, timeout_sec: float | None = None) -> None:
        """Wait at most ``timeout_sec`` (None: to the next service pass); run what is ready."""
        now = time.monotonic_ns()
        if now >= self._next_service:
            self._next_service = now + self._service_ns
            super().spin_once(timeout_sec=0.0)
            now = time.monotonic_ns()
        left = self._next_service - now
        if timeout_sec is not None and timeout_sec >= 0.0:
            left = min(left, int(timeout_sec * 1e9))
        nodes = self.get_nodes()
        subs = [s for n in nodes for s in n.subscriptions]
        timers = [t for n in nodes for t in n.timers]
        guards = [g for n in nodes for g in n.guards]
        sizes = (len(subs), len(timers), len(guards))
        if sizes != self._sizes:
            self._wait_set = _rclpy.WaitSet(sizes[0], sizes[2] + 1, sizes[1], 0, 0, 0,
                                            self._context.handle)
            self._sizes = sizes
        ws = self._wait_set
        ws.clear_entities()
        try:
            for sub in subs:
                ws.add_subscription(sub.handle)
            for tmr in timers:
                ws.add_timer(tmr.handle)
            for gc in guards:
                ws.add_guard_condition(gc.handle)
            ws.add_guard_condition(self._guard.handle)  # wake() and shutdown()
        except InvalidHandle:
            return  # an entity was destroyed meanwhile: rebuild on the next call
        ws.wait(max(0, left))
        ready = ws.get_ready_entities('subscription')
        if ready:
            for sub in subs:
                if sub.handle.pointer in ready:
                    try:
                        with sub.handle:
                            taken = sub.handle.take_message(sub.msg_type, sub.raw)
                    except InvalidHandle:
                        continue
                    if taken is None:
                        continue
                    if sub._callback_type is Subscription.CallbackType.MessageOnly:
                        sub.callback(taken[0])
                    else:
                        sub.callback(*taken)
        ready = ws.get_ready_entities('timer')
        if ready:
            for tmr in timers:
                if tmr.handle.pointer in ready:
                    try:
                        with tmr.handle:
                            if not tmr.handle.is_timer_ready():  # cancelled meanwhile
                                continue
                            tmr.handle.call_timer()
                    except InvalidHandle:
                        continue
                    tmr.callback()
        ready = ws.get_ready_entities('guard_condition')
        if ready:
            for gc in guards:
                if gc.handle.pointer in ready:
                    gc.callback()


def make_executor(name: str, context: Any) -> Any:
    """Return the executor ``name`` (``lean`` or ``single``) bound to ``context``."""
    if name == 'lean':
        return LeanExecutor(context=context)
    return SingleThreadedExecutor(context=context)


@dataclasses.dataclass(frozen=True)
class HostedNode:
    """One ``--node KIND --ros-args ...`` segment of the host's command line."""

    kind: str
    ros_args: tuple[str, ...]


class HostArgsError(ValueError):
    """The host's own command line is malformed."""


def parse_host_args(argv: list[str]) -> tuple[dict[str, str], list[HostedNode]]:
    """
    Split the host's command line into its options and its node segments.

    Parameters
    ----------
    argv
        The arguments after the program name.

    Returns
    -------
    tuple
        ``({'executor': ...}, [HostedNode, ...])``.

    Raises
    ------
    HostArgsError
        On an unknown option or kind, a segment without ``--ros-args`` or no node at all.

    """
    options = {'executor': 'lean'}
    segments: list[list[str]] = []
    i = 0
    while i < len(argv) and not segments:
        arg = argv[i]
        if arg == '--node':
            segments.append([])
        elif arg == '--executor' and i + 1 < len(argv):
            options['executor'] = argv[i + 1]
            i += 1
        else:
            raise HostArgsError(f'unknown argument {arg!r} (expected --executor or --node)')
        i += 1
    for arg in argv[i:]:
        if arg == '--node':
            segments.append([])
        else:
            segments[-1].append(arg)
    if options['executor'] not in EXECUTORS:
        raise HostArgsError(f'--executor must be one of {", ".join(EXECUTORS)}, got '
                            f'{options["executor"]!r}')
    if not segments:
        raise HostArgsError('no --node given')
    nodes = []
    for seg in segments:
        if not seg or seg[0] not in KINDS:
            raise HostArgsError(f'--node needs a kind ({", ".join(KINDS)}), got '
                                f'{seg[0] if seg else "nothing"!r}')
        if len(seg) < 2 or seg[1] != '--ros-args':
            raise HostArgsError(f'--node {seg[0]}: its arguments must start with --ros-args')
        nodes.append(HostedNode(kind=seg[0], ros_args=tuple(seg[1:])))
    return options, nodes


def _terminate(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def build_node(spec: HostedNode, context: Any = None) -> Any:
    """
    Construct one hosted node from its own ``--ros-args`` (global arguments ignored).

    Raises whatever its constructor raises; see :func:`describe_error`.
    """
    kind = KINDS[spec.kind]
    cls = getattr(importlib.import_module(kind.module), kind.cls)
    kwargs: dict[str, Any] = {'cli_args': list(spec.ros_args), 'use_global_arguments': False}
    if context is not None:
        kwargs['context'] = context
    return cls(spec.kind, **kwargs)


def describe_error(spec: HostedNode, exc: BaseException) -> tuple[str, int] | None:
    """
    Return the message and exit status the node's own executable gives for ``exc``.

    None when ``exc`` is not one of its configuration errors (a bug: let it propagate). An rcl
    error on the arguments (e.g. an unreadable ``--params-file``) is reported as its main()
    reports a refused ``rclpy.init``.
    """
    kind = KINDS[spec.kind]
    if isinstance(exc, kind.errors()):
        return kind.message.format(exc=exc), kind.status
    if isinstance(exc, (_rclpy.RCLError, _rclpy.RCLInvalidROSArgsError,
                        _rclpy.UnknownROSArgsError)):
        sep = ': error: ' if spec.kind == 'recorder' else ': invalid arguments: '
        return f'{spec.kind}{sep}{exc}', kind.status
    return None


def _spin(nodes: list[tuple[HostedNode, Any]], executor: Any, context: Any) -> None:
    """Spin until shutdown or, with a hosted sim, until the end of the mission and its linger."""
    sim = next((node for spec, node in nodes if spec.kind == 'sim'), None)
    if sim is None:
        while context.ok():
            executor.spin_once(timeout_sec=0.1)
        return
    # The sim's own run() waits on a wait set of its subscriptions and spins the executor only
    # every 50 ms, which would starve the hosted controllers: here the one executor runs every
    # node, the sim included (its executor-driven path, GRAPH.md lockstep unchanged).
    while context.ok() and not sim.done:
        executor.spin_once(timeout_sec=0.01)
    sim.linger(executor)


def main(argv: list[str] | None = None) -> int:
    """Run the host; return 0 on a clean stop or the end of the mission."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        options, specs = parse_host_args(argv)
    except HostArgsError as exc:
        print(f'compose_host: {exc}', file=sys.stderr)
        return 2
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=['compose_host'])
    signal.signal(signal.SIGTERM, _terminate)
    context = rclpy.get_default_context()
    nodes: list[tuple[HostedNode, Any]] = []
    status = 0
    executor = None
    try:
        for spec in specs:
            try:
                nodes.append((spec, build_node(spec)))
            except Exception as exc:  # noqa: B902 (mapped like the node's own main)
                described = describe_error(spec, exc)
                if described is None:
                    raise
                print(described[0], file=sys.stderr)
                status = described[1]
                return status
        names = ', '.join(node.get_fully_qualified_name() for _, node in nodes)
        print(f'compose_host: {len(nodes)} nodes in one process ({names}), executor '
              f'{options["executor"]}', flush=True)
        executor = make_executor(options['executor'], context)
        for _, node in nodes:
            executor.add_node(node)
        _spin(nodes, executor, context)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for spec, node in reversed(nodes):
            if spec.kind == 'recorder':
                try:
                    node.close()
                except Exception as exc:  # noqa: B902 (the other nodes must still go down)
                    print(f'recorder: error closing the bag: {exc}', file=sys.stderr)
                    status = status or 1
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        for _, node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == '__main__':
    # Run as a file: import the package uav_tactics_tools from scripts/, not this folder's
    # modules as top-level ones.
    _here = str(Path(__file__).resolve().parent)
    sys.path[:] = [p for p in sys.path if str(Path(p or '.').resolve()) != _here]
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main())
