"""The one ``main`` of every node process: init, spin until SIGINT/SIGTERM, clean up in finally."""

from __future__ import annotations

import sys
from collections.abc import Callable

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

# Keyword defaults of the nodes that work every tick. Parameters are read once at start-up, and the
# six parameter services per node sit in every wait of the executor: without them lock-step runs
# about 15 % faster (bench/lockstep_speed.py: 81 -> 97 ticks/s). Pass start_parameter_services=True
# to get them back (e.g. for `ros2 param` on an apt install).
NODE_DEFAULTS: dict[str, object] = {'start_parameter_services': False}


def run_node(factory: Callable[[], Node], prog: str, args: list[str] | None = None) -> int:
    """Create the node with ``factory`` and spin it; a ``ValueError`` while creating it (bad config)
    is printed as ``prog: message`` and gives exit code 2.

    The node may define ``shutdown()``, called before it is destroyed (e.g. to stop a robot).
    rclpy 7.1.6's EventsExecutor is not used: here it ignored SIGINT, busy-looped and lost the
    first messages of transient-local topics. ``-h``/``--help`` (before any ``--ros-args``) prints the
    node module's docstring, which lists the parameters.
    """
    argv = list(sys.argv[1:] if args is None else args)
    own = argv[:argv.index('--ros-args')] if '--ros-args' in argv else argv
    if '-h' in own or '--help' in own:
        doc = (sys.modules.get(getattr(factory, '__module__', '')) or sys.modules['__main__']).__doc__ or ''
        print(f'usage: {prog} [--ros-args -p NAME:=VALUE ... | --params-file FILE]\n\n{doc.strip()}')
        return 0
    rclpy.init(args=args)
    node: Node | None = None
    try:
        node = factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except ValueError as exc:
        if node is not None:
            raise
        print(f'{prog}: {exc}', file=sys.stderr)
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (RCLError, RuntimeError):
        # A signal shut the context down while a callback was publishing or taking a message
        # (rclpy raises RuntimeError from take_message then): a normal exit.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            shutdown = getattr(node, 'shutdown', None)
            if callable(shutdown):
                shutdown()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
