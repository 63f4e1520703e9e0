"""Evaluating substitutions in the launch context, and the ament index they look packages up in.

The context holds what launch keeps per launch: the launch configurations (arguments and
``let``), the environment, both scoped by groups, and the processes resolved so far.
"""
from __future__ import annotations

import importlib
import math
import os
import shutil
from collections.abc import Callable, Mapping
from typing import Optional

from .frontend import LaunchError, Sub, is_plain

# ----------------------------------------------------------------------------------------
# The ament index, as ament_index_python and `ros2 run` read it.


def find_package_prefix(package: str, environ: Optional[Mapping[str, str]] = None) -> str:
    """Return the AMENT_PREFIX_PATH entry where ``package`` is registered."""
    environ = os.environ if environ is None else environ
    search = environ.get('AMENT_PREFIX_PATH', '')
    if not search:
        raise LaunchError('AMENT_PREFIX_PATH is not set (source setup.bash first)')
    for prefix in search.split(os.pathsep):
        marker = os.path.join(prefix, 'share', 'ament_index', 'resource_index', 'packages',
                              package)
        if prefix and os.path.isfile(marker):
            return prefix
    raise LaunchError(f"package '{package}' not found, searching: {search.split(os.pathsep)}")


def find_package_share(package: str, environ: Optional[Mapping[str, str]] = None) -> str:
    return os.path.join(find_package_prefix(package, environ), 'share', package)


def find_executable(package: str, executable: str, environ: Mapping[str, str]) -> str:
    """launch_ros's ExecutableInPackage, which is what `ros2 run` does too."""
    prefix = find_package_prefix(package, environ)
    libexec = os.path.join(prefix, 'lib', package)
    if not os.path.exists(libexec):
        raise LaunchError(f"package '{package}' found at '{prefix}', but libexec directory "
                          f"'{libexec}' does not exist")
    found = shutil.which(executable, path=libexec)
    if found is None:
        raise LaunchError(f"executable '{executable}' not found on the libexec directory "
                          f"'{libexec}'")
    return found


# ----------------------------------------------------------------------------------------
# The launch context.

class Context:
    def __init__(self, path: str, configs: dict, environ: dict, params_dir: Optional[str],
                 warn: Callable[[str], None]):
        self.path, self.configs, self.env = path, configs, environ
        self.params_dir, self.warn = params_dir, warn
        self.stack: list = []
        self.specs: list = []    # the ProcessSpecs resolved so far

    def push(self):
        self.stack.append((dict(self.configs), dict(self.env)))

    def pop(self):
        self.configs, self.env = self.stack.pop()

    def perform(self, parts: list) -> str:
        return ''.join(p if isinstance(p, str) else self.substitute(p) for p in parts)

    def substitute(self, sub: Sub) -> str:
        return _EVALUATE[sub.name](self, sub.args)

    def var(self, args: list) -> str:
        name = self.perform(args[0])
        if name in self.configs:
            return self.configs[name]
        if len(args) == 2:
            return self.perform(args[1])
        raise LaunchError(f"launch configuration '{name}' does not exist")

    def environment(self, args: list) -> str:
        default = self.perform(args[1]) if len(args) == 2 else None
        name = self.perform(args[0])
        value = self.env.get(name, default)
        if value is None:
            raise LaunchError(f"environment variable '{name}' does not exist")
        return value

    def evaluate(self, args: list) -> str:
        # launch's PythonExpression: eval() with math's names in scope, the result as str().
        modules = ['math']
        if len(args) == 2:
            if not is_plain(args[1]):
                raise LaunchError('the module list of $(eval) must be plain text')
            modules = [m.strip() for m in ''.join(args[1]).split(',')]
        expression = self.perform(args[0])
        scope: dict = {}
        try:
            for name in modules:
                module = importlib.import_module(name)
                if module is math:
                    scope.update(vars(math))
                scope[module.__name__] = module
            return str(eval(expression, {}, scope))  # noqa: S307 - launch's semantics
        except Exception as exc:
            raise LaunchError(f'$(eval) of {expression!r} failed: {type(exc).__name__}: '
                              f'{exc}') from None


# One evaluator per name of frontend.SUBSTITUTIONS (the grammar admits no other).
_EVALUATE = {
    'var': Context.var,
    'env': Context.environment,
    'eval': Context.evaluate,
    'find-pkg-share': lambda ctx, args: find_package_share(ctx.perform(args[0]), ctx.env),
    'find-pkg-prefix': lambda ctx, args: find_package_prefix(ctx.perform(args[0]), ctx.env),
    'dirname': lambda ctx, args: os.path.dirname(ctx.path),
}
