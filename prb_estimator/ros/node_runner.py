"""
The main loop of a node's process: rclpy.init, spin until SIGINT/SIGTERM, a clean shutdown.

The executor is the node's default or the one a `--executor NAME` argument names.
"""
from __future__ import annotations

import faulthandler
import gc
import signal
import sys
import threading
from typing import Callable

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from prb_estimator.core.parameters.schema import ParameterError
from prb_estimator.ros import publish_counts
from prb_estimator.ros.executors import EXECUTORS, make_executor

# of run_node (a node may choose its own): rclpy's EventsExecutor costs the least CPU per callback
# (bench/bench_lab_nodes.py, bench/bench_estimator_latency.py --executors) and, spun from the main
# thread, lets a node's worker threads run while it waits
DEFAULT_EXECUTOR = 'events'
# s run_node waits for running callbacks at exit (Bringup.stop allows 5 before SIGTERM)
SHUTDOWN_WAIT = 2.0
# s after the stop: a node not gone by then writes every thread's stack to its log
EXIT_STACKS_AFTER = 4.0


def take_executor_option(argv: list, default: str = DEFAULT_EXECUTOR) -> tuple[str, list]:
    """Return (executor name, argv without it) from a `--executor NAME` before any --ros-args."""
    argv = list(argv)
    end = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    for i, a in enumerate(argv[:end]):
        if a == '--executor' or a.startswith('--executor='):
            name = a.split('=', 1)[1] if '=' in a else (argv[i + 1] if i + 1 < end else '')
            del argv[i:i + (1 if '=' in a else 2)]
            return name, argv
    return default, argv


def run_node(node_factory: Callable[[], Node], args=None, executor_factory=None,
             default_executor: str = DEFAULT_EXECUTOR) -> int:
    """
    Run rclpy.init, build the node, spin until SIGINT/SIGTERM, then shut down cleanly.

    rclpy's own signal handler would shut the context down at SIGINT before the node could
    publish its last messages, so both signals only set a flag here (raising from the handler
    could land inside a C++ call and surface as a RuntimeError); the spin wakes every 0.1 s to
    see it, and the node's optional ``before_exit()`` then runs with a valid context (for
    example to publish zero coil currents); the executor's running callbacks then finish before
    the node is destroyed. A process still alive EXIT_STACKS_AFTER s after the stop writes every
    thread's stack to stderr (its log). A ParameterError at construction exits with status 2
    and the message. The executor is `default_executor`, or the one named by a
    `--executor NAME` argument (see :func:`make_executor`), or what `executor_factory` (called
    after rclpy.init) builds.
    """
    name, args = take_executor_option(sys.argv if args is None else args, default_executor)
    if name not in EXECUTORS:
        print(f'[error] --executor must be one of {", ".join(EXECUTORS)}, got {name!r}',
              file=sys.stderr)
        return 2
    # a crash leaves every thread's stack in the node's log
    faulthandler.enable(all_threads=True)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    publish_counts.install_from_env()       # (PRB_PUBLISH_COUNTS_DIR: the demo's rate table)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    node = None
    code = 0
    executor = executor_factory() if executor_factory is not None else make_executor(name)
    try:
        node = node_factory()
        gc.collect()
        # start-up objects leave the collector's sight: shorter GC pauses in the loop
        gc.freeze()
        executor.add_node(node)
        while rclpy.ok() and not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
    except ParameterError as exc:
        print(f'[error] {exc}', file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        # a node that does not exit in time (Bringup.stop's SIGTERM comes 5 s after SIGINT)
        # says where it hangs, even from the interpreter's own finalization
        faulthandler.dump_traceback_later(EXIT_STACKS_AFTER, exit=False)
        if node is not None:
            # (a lifecycle node's on_shutdown is a transition)
            hook = getattr(node, 'before_exit', None)
            if hook is not None:
                try:
                    hook()
                except Exception as exc:  # never mask the shutdown
                    print(f'[warn] before_exit failed: {exc}', file=sys.stderr)
            executor.remove_node(node)
        # callbacks still running in an executor thread finish before the node is destroyed
        if not executor.shutdown(timeout_sec=SHUTDOWN_WAIT):
            print(f'[warn] callbacks still running {SHUTDOWN_WAIT:g} s after the stop',
                  file=sys.stderr)
        if node is not None:
            fqn = node.get_fully_qualified_name()
            node.destroy_node()             # (its worker threads publish no more)
            publish_counts.write(fqn)
        rclpy.try_shutdown()
    return code
