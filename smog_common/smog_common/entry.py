"""The nodes' executables, light enough that a stop asked for while one still loads is quiet.

A console script imports its entry point's module before any of ours runs, and a node module
imports numpy, scipy, torch and rclpy: seconds on a loaded machine. A launch stopped in that
time (one refused, a demo's --timeout) used to print a KeyboardInterrupt traceback from
inside some import. The executables point here instead: until `spin.run` takes SIGINT over,
it ends the process at once, with nothing yet made to tear down.
"""
import importlib
import os
import signal


def node(module: str):
    """The `main` of an executable that runs `module.main` (a node module's, via spin.run)."""
    def main(args=None):
        signal.signal(signal.SIGINT, lambda *_: os._exit(0))
        importlib.import_module(module).main(args)
    return main
