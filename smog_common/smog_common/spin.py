"""The one way every smog node runs: Jazzy's shutdown idiom, and bad parameters as one line.

    try: spin / except (KeyboardInterrupt, ExternalShutdownException) / finally: destroy_node();
    rclpy.try_shutdown()   (no `with rclpy.init()`: that is newer than Jazzy)
"""
import faulthandler
import signal
import sys

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException


def run(node_class, args=None) -> None:
    # A node still running when the launcher escalates to SIGTERM is stuck: say where (every
    # thread's stack, on stderr), then let rclpy's handler go on as usual.
    faulthandler.register(signal.SIGTERM, all_threads=True, chain=True)
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = node_class()
        except (ValueError, OSError, ParameterException) as e:  # bad parameters or files
            print(f'[FATAL] [{node_class.__name__}]: {e}', file=sys.stderr)
            raise SystemExit(1) from None
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:
        # Seen under load: SIGINT shuts the context down while the executor is taking a
        # message, and the take fails ("Unable to convert call argument"). That is shutdown;
        # any RuntimeError while the context is still up is a real error.
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
