"""The one way every smog node runs: Jazzy's shutdown idiom, and bad parameters as one line.

    spin until SIGINT or node.done / finally: close(); leave (rclpy.try_shutdown() if no
    node was built)   (no `with rclpy.init()`: that is newer than Jazzy)

SIGINT is neither rclpy's signal handler (which shuts the context down from a thread of its
own) nor Python's KeyboardInterrupt (raised between any two bytecodes, also inside rclpy's
message conversion, where pybind11 turns it into a RuntimeError and the node dies with a
traceback and exit status 1: seen at a mission's end under a flood). It only sets a flag that
the loop reads at its next wake, so teardown is one thread, in order: spin ends, the node's
own `close()` (a checkpoint, a journal, a MAVLink link), and the process exits. Neither the
node nor the context is torn down by rcl: rcl_node_fini hung now and then after SIGINT (about
once in 40 missions, with either signal handling), holding the GIL, and so did rcl_shutdown
(the context's, seen on a loaded machine at a mission's end), each until the launcher's
SIGTERM made the process's exit status a failure; the process's end releases everything
instead (its DDS participant was never destroyed either way: that is rmw's context fini).
"""
import faulthandler
import os
import signal
import sys
import threading

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

# Python runs a signal handler only between bytecodes: the executor wakes at least this often.
_WAKE_S = 0.1


def run(node_class, args=None) -> None:
    """Run one node of `node_class` until SIGINT or its `done`."""
    run_nodes(lambda: [node_class()], node_class.__name__, args)


def run_nodes(make, name: str, args=None, executor=SingleThreadedExecutor) -> None:
    """Run the nodes `make()` builds in one executor (composition: one process hosts many),
    until SIGINT or every node is `done`; `name` labels a refusal of their parameters."""
    # A node still running when the launcher escalates to SIGTERM is stuck: say where (every
    # thread's stack, on stderr), then die as SIGTERM does.
    faulthandler.register(signal.SIGTERM, all_threads=True, chain=True)
    # Until the nodes are built, Ctrl-C interrupts whatever they wait for.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    nodes = []
    stop = threading.Event()
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
        try:
            nodes = make()
        except (ValueError, OSError, ParameterException) as e:  # bad parameters or files
            print(f'[FATAL] [{name}]: {e}', file=sys.stderr)
            raise SystemExit(1) from None
        signal.signal(signal.SIGINT, lambda *_: stop.set())
        executor = executor()
        for node in nodes:
            executor.add_node(node)
        while rclpy.ok() and not stop.is_set() and \
                not all(getattr(node, 'done', False) for node in nodes):
            executor.spin_once(timeout_sec=_WAKE_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in nodes:
            if hasattr(node, 'close'):
                node.close()
        if not nodes:
            rclpy.try_shutdown()
    if nodes:  # spun to their end: leave, not through rcl's teardown (above)
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)
