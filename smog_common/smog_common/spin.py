"""The one way every smog node runs: Jazzy's shutdown idiom, and bad parameters as one line.

    try: spin / except (KeyboardInterrupt, ExternalShutdownException) / finally: destroy_node();
    rclpy.try_shutdown()   (no `with rclpy.init()`: that is newer than Jazzy)

SIGINT is Python's own KeyboardInterrupt, not rclpy's signal handler: that handler shuts the
context down from its own thread, and a node destroyed on the main thread meanwhile could
hang in rcl_node_fini holding the GIL (seen about once in 40 missions: the launcher then had to
SIGTERM it). Here teardown is one thread, in order: spin ends, the node is destroyed, the
context is shut down.
"""
import faulthandler
import signal
import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

# Python runs a signal handler only between bytecodes: the executor wakes at least this often.
_WAKE_S = 0.1


def run(node_class, args=None) -> None:
    # A node still running when the launcher escalates to SIGTERM is stuck: say where (every
    # thread's stack, on stderr), then die as SIGTERM does.
    faulthandler.register(signal.SIGTERM, all_threads=True, chain=True)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        try:
            node = node_class()
        except (ValueError, OSError, ParameterException) as e:  # bad parameters or files
            print(f'[FATAL] [{node_class.__name__}]: {e}', file=sys.stderr)
            raise SystemExit(1) from None
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok():
            executor.spin_once(timeout_sec=_WAKE_S)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
