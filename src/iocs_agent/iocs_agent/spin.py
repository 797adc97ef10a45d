"""The one ``main`` of every node process, and the one place the executor is chosen.

:func:`run_node` (one node) and :func:`run_nodes` (several nodes, e.g. packed agents) init rclpy,
create the nodes, spin them on one executor until SIGINT/SIGTERM, and clean up in ``finally``.

The executor is ``IOCS_EXECUTOR`` from the environment, else the node's own choice (``executor=``
of :func:`run_node`), else :data:`DEFAULT_EXECUTOR`:

``events``   rclpy's C++ ``EventsExecutor``, spun with a timeout (see :func:`spin`)
``single``   rclpy's ``SingleThreadedExecutor`` (rebuilds its wait set in Python for every message)
``multi``    rclpy's ``MultiThreadedExecutor`` (2 threads)
``waitset``  :class:`WaitSetExecutor`, a lean loop of ours over one rcl wait set

Measured on this 2-core machine (bench/scale.py): the events executor costs the least CPU per
message and per node, but it is not the default: the bridge crashed in it (``SystemError: null
argument to internal routine`` from ``spin_once``, with its I/O thread publishing). The nodes whose
callbacks all run in the executor's thread (agents, simulator, referee, recorder, nearby, and the
orchestrator's monitor) choose it (:data:`LEAN_EXECUTOR`): lock-step scenario A then needs 6-8
instead of 13 ms of CPU per tick and runs at 190-220 instead of 118 ticks/s (bench/scale.py, one
invocation). Nodes with threads of their own (bridge, vision, camera, live view, replay, emulated
robots) keep :data:`DEFAULT_EXECUTOR`. The events executor's faults seen here before (it ignored SIGINT and
SIGTERM, and busy-looped at 0.15 core with nothing to do) both come from ``EventsExecutor.spin()`` without a
timeout, and go away when it is spun with a timeout and a timer that checks for signals (:func:`spin`).

Signals: SIGINT and SIGTERM set a flag that :func:`spin`'s timer reads every :data:`SPIN_PERIOD`; the
loop ends then (after the callbacks already waiting). rclpy's own handlers raise KeyboardInterrupt
inside whichever callback runs, which the events executor logs as a FATAL error with a traceback
before it ends the process.
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable, Sequence
from typing import Any

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.subscription import Subscription
from rclpy.task import Future

# Keyword defaults of the nodes that work every tick. Parameters are read once at start-up, and the
# six parameter services per node sit in every wait of the executor: without them lock-step runs
# about 15 % faster (bench/lockstep_speed.py: 81 -> 97 ticks/s). Pass start_parameter_services=True
# to get them back (e.g. for `ros2 param` on an apt install).
NODE_DEFAULTS: dict[str, object] = {'start_parameter_services': False}

EXECUTOR_ENV = 'IOCS_EXECUTOR'
EXECUTORS = ('events', 'single', 'multi', 'waitset')
# The events executor costs less CPU per message, but crashed here in the bridge (SystemError: null
# argument to internal routine, in spin_once, with the bridge's I/O thread publishing): opt-in only.
DEFAULT_EXECUTOR = 'single'
# The choice of nodes that call rclpy from the executor's thread only (see the module docstring).
LEAN_EXECUTOR = 'events'
# s: how late a signal (or a node's done()) is seen by spin(); its spin() without a timeout busy-loops and
# never returns to Python, so signals were never handled.
SPIN_PERIOD = 0.2


def executor_kind(environ: dict[str, str] | None = None, default: str = DEFAULT_EXECUTOR) -> str:
    """The executor named by ``IOCS_EXECUTOR``, else ``default``.

    Raises:
        ValueError: an unknown name.
    """
    kind = (os.environ if environ is None else environ).get(EXECUTOR_ENV, '') or default
    if kind not in EXECUTORS:
        raise ValueError(f'{EXECUTOR_ENV}={kind!r}: must be one of {", ".join(EXECUTORS)}')
    return kind


def make_executor(kind: str | None = None, context: Context | None = None) -> Any:
    """An executor of the given kind (default :func:`executor_kind`) on ``context``."""
    kind = kind or executor_kind()
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if kind == 'single':
        return SingleThreadedExecutor(context=context)
    if kind == 'multi':
        return MultiThreadedExecutor(num_threads=2, context=context)
    if kind == 'waitset':
        return WaitSetExecutor(context=context)
    raise ValueError(f'unknown executor {kind!r}: must be one of {", ".join(EXECUTORS)}')


def spin(executor: Any, context: Context | None = None, stop: Callable[[], bool] = lambda: False) -> None:
    """Spin until ``stop()`` holds or the context is shut down.

    Never the events executor's ``spin()``: it busy-loops and does not see signals (see the module
    docstring). The events executor is spun by ``spin_until_future_complete`` with a timeout, which
    handles messages in C++ until the future is done; a steady timer of :data:`SPIN_PERIOD` on the
    first node checks ``stop()`` and completes the future. The timer is needed: the timeout alone is
    honoured only when the queue is empty, and under a steady flood a SIGTERM was acted on after 17 s
    instead of 0.3 s. ``spin_once`` in a Python loop returned after every message and cost about a
    third more CPU per message (README, "Measured here"). So ``stop()`` is seen at the timer's next
    tick, not after the next message (later if callbacks already waiting take longer: they run first).
    Other executors: ``spin_once`` in a loop.
    """
    context = context or executor.context
    nodes = list(executor.get_nodes()) if isinstance(executor, _rclpy.EventsExecutor) else []
    ended = Future()

    def check() -> None:
        if not ended.done() and (stop() or not context.ok()):
            ended.set_result(None)

    steady = Clock(clock_type=ClockType.STEADY_TIME)
    timer = nodes[0].create_timer(SPIN_PERIOD, check, clock=steady) if nodes else None
    try:
        while context.ok() and not stop():
            if timer is None:
                executor.spin_once(timeout_sec=SPIN_PERIOD)
                continue
            if ended.done():  # a stop() that held when checked and no longer does: wait for the next
                ended = Future()
            executor.spin_until_future_complete(ended, timeout_sec=SPIN_PERIOD)
    finally:
        if timer is not None and context.ok():
            nodes[0].destroy_timer(timer)


class StopSignals:
    """While installed, SIGINT and SIGTERM only set :attr:`received` (see the module docstring).

    A loop that would rather unwind by ``KeyboardInterrupt`` calls :meth:`check` where that is safe,
    and sets :attr:`raise_at_once` where nothing of rclpy runs (e.g. while it waits for children).
    Raised from the handler inside an rclpy call, the exception can come out as something else:
    pybind11 turns it into ``RuntimeError: Unable to convert call argument`` while it converts a
    message (the orchestrator once ended a Ctrl-C'd run that way, exit 1 instead of 130).
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, raise_at_once: bool = False) -> None:
        self.received: int | None = None
        self.raise_at_once = raise_at_once
        self._previous: dict[int, Any] = {}

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self.received = signum
        if self.raise_at_once:
            raise KeyboardInterrupt

    def __call__(self) -> bool:
        return self.received is not None

    def check(self) -> None:
        """Raise ``KeyboardInterrupt`` if a signal has been received."""
        if self.received is not None:
            raise KeyboardInterrupt

    def __enter__(self) -> StopSignals:
        self.received, self._previous = None, {}
        for sig in self.SIGNALS:
            try:
                self._previous[sig] = signal.signal(sig, self._on_signal)
            except ValueError:  # not the main thread: leave the handlers alone
                pass
        return self

    def __exit__(self, *_exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def clock_ns(node: Node) -> Callable[[], int]:
    """The node clock's now [ns] as a function, for callbacks that run for every message:
    ``Clock.now()`` builds an rclpy ``Time`` each call (10 us, against 2 us for the clock's handle)."""
    handle = node.get_clock().handle
    return lambda: handle.get_now().nanoseconds


def _doc_of(factory: Callable[..., Any]) -> str:
    return (sys.modules.get(getattr(factory, '__module__', '')) or sys.modules['__main__']).__doc__ or ''


def run_node(factory: Callable[[], Node], prog: str, args: list[str] | None = None,
             executor: str = DEFAULT_EXECUTOR) -> int:
    """Create the node with ``factory`` and spin it on ``executor`` (unless ``IOCS_EXECUTOR`` says
    otherwise); a ``ValueError`` while creating it (bad config) is printed as ``prog: message`` and
    gives exit code 2.

    The node may define ``shutdown()``, called before it is destroyed (e.g. to stop a robot), and
    ``done() -> bool``: the process ends (exit code 0) once it holds (checked as the signals are).
    ``-h``/``--help`` (before any ``--ros-args``) prints the node module's docstring, which lists the
    parameters.
    """
    argv = list(sys.argv[1:] if args is None else args)
    own = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    if '-h' in own or '--help' in own:
        print(f'usage: {prog} [--ros-args -p NAME:=VALUE ... | --params-file FILE]\n\n{_doc_of(factory).strip()}')
        return 0
    return run_nodes([factory], prog, args, executor)


def run_nodes(factories: Sequence[Callable[[], Node]], prog: str, args: list[str] | None = None,
              executor: str = DEFAULT_EXECUTOR) -> int:
    """Create one node per factory, in order, and spin them all on one executor (see :func:`run_node`).

    A ``ValueError`` while creating any of them destroys those already created and gives exit code 2.
    """
    try:
        kind = executor_kind(default=executor)
    except ValueError as exc:
        print(f'{prog}: {exc}', file=sys.stderr)
        return 2
    with StopSignals() as stop:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        nodes: list[Node] = []
        try:
            try:
                for factory in factories:
                    nodes.append(factory())
            except ValueError as exc:
                print(f'{prog}: {exc}', file=sys.stderr)
                return 2
            loop = make_executor(kind)
            for node in nodes:
                loop.add_node(node)
            done = [node.done for node in nodes if callable(getattr(node, 'done', None))]
            spin(loop, stop=lambda: stop() or any(d() for d in done))
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except (RCLError, RuntimeError):
            # The context was shut down while a callback was publishing or taking a message (rclpy
            # raises RuntimeError from take_message then): a normal exit.
            if rclpy.ok():
                raise
        finally:
            for node in nodes:
                shutdown = getattr(node, 'shutdown', None)
                if callable(shutdown):
                    shutdown()
                node.destroy_node()
            rclpy.try_shutdown()
    return 0


class WaitSetExecutor:
    """A lean single-threaded loop over one rcl wait set (subscriptions, timers, services, clients,
    guards).

    What rclpy's executors do per wait in Python (a generator, a Task per ready entity, the wait set
    built again from every node's entities) is cut to: rebuild the wait set only when the nodes'
    entities change, wait, and call the callbacks of what is ready, directly. No callback groups,
    coroutines or waitables (QoS event handlers): nodes whose per-tick endpoints have no event
    handlers (:mod:`iocs_agent.qos`) lose nothing.
    """

    def __init__(self, context: Context | None = None) -> None:
        from rclpy.guard_condition import GuardCondition
        from rclpy.impl.implementation_singleton import rclpy_implementation
        from rclpy.signals import SignalHandlerGuardCondition

        self._rclpy = rclpy_implementation
        self.context = context or rclpy.get_default_context()
        self._nodes: list[Node] = []
        self._wake = GuardCondition(None, None, context=self.context)
        self._sigint = SignalHandlerGuardCondition(context=self.context)
        self.context.on_shutdown(self.wake)
        self._signature: tuple[tuple[int, int, int, int], ...] = ()
        self._wait_set: Any = None
        self._subs: dict[int, Any] = {}
        self._timers: dict[int, Any] = {}
        self._services: dict[int, Any] = {}
        self._clients: dict[int, Any] = {}

    def add_node(self, node: Node) -> bool:
        if node in self._nodes:
            return False
        self._nodes.append(node)
        self.wake()
        return True

    def remove_node(self, node: Node) -> None:
        if node in self._nodes:
            self._nodes.remove(node)
            self.wake()

    def get_nodes(self) -> list[Node]:
        return list(self._nodes)

    def wake(self) -> None:
        try:
            self._wake.trigger()
        except Exception:  # noqa: BLE001 - already destroyed at shutdown
            pass

    def shutdown(self, timeout_sec: float | None = None) -> bool:
        self._nodes.clear()
        self._wait_set = None
        return True

    def _rebuild(self) -> None:
        subs = [s for n in self._nodes for s in n.subscriptions]
        timers = [t for n in self._nodes for t in n.timers]
        services = [s for n in self._nodes for s in n.services]
        clients = [c for n in self._nodes for c in n.clients]
        self._subs = {s.handle.pointer: s for s in subs}
        self._timers = {t.handle.pointer: t for t in timers}
        self._services = {s.handle.pointer: s for s in services}
        self._clients = {c.handle.pointer: c for c in clients}
        self._wait_set = self._rclpy.WaitSet(len(subs), 2, len(timers), len(clients), len(services), 0,
                                             self.context.handle)

    def _current_signature(self) -> tuple[tuple[int, int, int, int], ...]:
        return tuple((len(n._subscriptions), len(n._timers), len(n._services), len(n._clients))  # noqa: SLF001
                     for n in self._nodes)

    def spin_once(self, timeout_sec: float | None = None) -> None:
        signature = self._current_signature()
        if signature != self._signature or self._wait_set is None:
            self._rebuild()
            self._signature = signature
        ws = self._wait_set
        ws.clear_entities()
        for sub in self._subs.values():
            ws.add_subscription(sub.handle)
        for timer in self._timers.values():
            ws.add_timer(timer.handle)
        for srv in self._services.values():
            ws.add_service(srv.handle)
        for client in self._clients.values():
            ws.add_client(client.handle)
        ws.add_guard_condition(self._wake.handle)
        ws.add_guard_condition(self._sigint.handle)
        ws.wait(-1 if timeout_sec is None else int(timeout_sec * 1e9))
        if not self.context.ok():
            raise ExternalShutdownException()
        for pointer in ws.get_ready_entities('timer'):
            timer = self._timers[pointer]
            if timer.handle.is_timer_ready():
                timer.handle.call_timer()
                timer.callback()
        for pointer in ws.get_ready_entities('subscription'):
            sub = self._subs[pointer]
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
            if taken is not None:
                if sub._callback_type is Subscription.CallbackType.MessageOnly:  # noqa: SLF001
                    sub.callback(taken[0])
                else:
                    sub.callback(*taken)
        for pointer in ws.get_ready_entities('service'):
            srv = self._services[pointer]
            request, header = srv.handle.service_take_request(srv.srv_type.Request)
            if header is not None:
                srv.send_response(srv.callback(request, srv.srv_type.Response()), header)
        for pointer in ws.get_ready_entities('client'):
            client = self._clients[pointer]
            header, response = client.handle.take_response(client.srv_type.Response)
            if header is None:
                continue
            try:
                future = client.get_pending_request(header.request_id.sequence_number)
            except KeyError:  # the request was given up (remove_pending_request)
                continue
            future.set_result(response)
