"""Run a ROS 2 YAML launch file with smog's runner (smog_bringup.launcher; no `ros2 launch` here).

    python -m smog_bringup.launch_main [FILE | PKG FILE] [name:=value ...] [--dry-run] [--show-args]
    ros2 run smog_bringup launch ...     (the same: smog_bringup's console script `launch`)

With no FILE, runs smog_bringup's installed mission.launch.yaml. A mission file that takes
`security` and `keystore` is secured with a fresh keystore, made for the launch in its
parameter folder and removed with it, unless keystore:=DIR (or $SMOG_KEYSTORE) names one or
security:=false. PKG FILE finds FILE in the
package's share directory, as `ros2 launch PKG FILE` does. Exit status: that of the mission
(0 clean, 1 a process failed), or 2 when the file or its arguments are wrong, or a node's
parameters would be refused (smog_bringup.preflight: each problem once, no node started).

What the mission file resolves to (map_origin, assimilator_parameters) is read here too, for
the demo and the replay alike.
"""

import argparse
import os
import shutil
import sys
import tempfile

from smog_bringup import launcher, preflight
from smog_bringup.geo_outputs import parse_origin
from smog_bringup.launcher.actions import Arg
from smog_common import keystore

PARAMS_DIR_ENV = 'SMOG_LAUNCH_PARAMS_DIR'
ERROR = 'launch: error: '   # the start of each line of what the launch refuses (exit 2)
DEFAULT_PACKAGE, DEFAULT_FILE = 'smog_bringup', 'mission.launch.yaml'


def _find_in_share(package: str, file_name: str) -> str:
    # ros2launch's get_share_file_path_from_package: the one file of that name under share/.
    share = launcher.find_package_share(package)
    found = [os.path.join(root, file_name) for root, _, files in os.walk(share)
             if file_name in files]
    if not found:
        raise launcher.LaunchError(f"file '{file_name}' was not found in the share directory of "
                                   f"package '{package}' which is at '{share}'")
    if len(found) > 1:
        raise launcher.LaunchError(f"multiple files named '{file_name}' found in the share "
                                   f"directory of package '{package}': {found}")
    return found[0]


def launch_file(positional: list) -> str:
    """The launch file that FILE or PKG FILE name; none: smog_bringup's mission.launch.yaml."""
    if not positional:
        try:
            return _find_in_share(DEFAULT_PACKAGE, DEFAULT_FILE)
        except launcher.LaunchError as exc:
            raise launcher.LaunchError(f'{exc} (is the workspace built? make setup)') from None
    if len(positional) == 1:
        if os.path.isfile(positional[0]):
            return positional[0]
        raise launcher.LaunchError(f"no launch file '{positional[0]}' (to name a package's "
                                   'launch file, give PKG FILE)')
    if len(positional) == 2:
        return _find_in_share(*positional)
    raise launcher.LaunchError(f'expected FILE or PKG FILE, got {positional}')


def map_origin(arguments: dict):
    """The mission's map_origin, geo_outputs.parse_origin() of the launch file's map_origin
    argument: as given in ``arguments``, else its default. ValueError when it is no [lat,
    lon, alt]."""
    text = arguments.get('map_origin')
    if text is None:
        description = launcher.LaunchDescription(launch_file([]))
        (arg,) = [a for a in description.actions if isinstance(a, Arg) and a.name == 'map_origin']
        if arg.default is None or not all(isinstance(p, str) for p in arg.default):
            raise ValueError(f'the launch argument map_origin has no literal default: '
                             f'{arg.default!r}')
        text = ''.join(arg.default)
    return parse_origin(text)


def assimilator_parameters(arguments: dict) -> dict:
    """The assimilator's parameters as the mission launch file gives them with ``arguments``:
    its params files' entries for it, in command-line order (later ones win, as in rcl)."""
    description = launcher.LaunchDescription(launch_file([]))
    with tempfile.TemporaryDirectory() as params_dir:
        specs = description.resolve(arguments, params_dir=params_dir)
        spec = next(s for s in specs if s.node_name == '/assimilator')
        return preflight.node_parameters(spec.cmd, spec.node_name)


def with_keystore(description, arguments: list, folder: str, say=print) -> list:
    """The arguments, plus keystore:=a fresh keystore in `folder` when the file takes one, the
    mission is secured (security is not false) and no keystore is named (nor $SMOG_KEYSTORE)."""
    declared = {a.name: a for a in description.arguments}
    if not {'security', 'keystore', 'n_drones'} <= set(declared):
        return arguments
    given = dict(w.split(':=', 1) for w in arguments)
    security = given.get('security', (declared['security'].default or '').strip("'"))
    if security.lower() == 'false' or given.get('keystore') or \
            ('keystore' not in given and os.environ.get(keystore.KEYSTORE_ENV)):
        return arguments
    n = given.get('n_drones', (declared['n_drones'].default or '').strip("'"))
    try:
        n_drones = int(n)
    except ValueError:
        raise launcher.LaunchError(f'n_drones {n!r} is no number of drones') from None
    root = os.path.join(folder, 'keystore')
    try:
        mission = keystore.create(root, n_drones)
    except keystore.KeystoreError as exc:
        raise launcher.LaunchError(str(exc)) from None
    say(f'[INFO] [launch]: a fresh keystore for this launch (mission {mission}): {root}')
    return [w for w in arguments if not w.startswith('keystore:=')] + [f'keystore:={root}']


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog='launch', description='Run a ROS 2 YAML launch file (a subset of '
        "'ros2 launch', for machines without it).")
    parser.add_argument('words', nargs='*', metavar='FILE | PKG FILE | name:=value',
                        help='the launch file (default: smog_bringup mission.launch.yaml) '
                        'and launch arguments')
    parser.add_argument('--dry-run', action='store_true',
                        help='print the resolved command lines instead of starting them')
    parser.add_argument('-s', '--show-args', '--show-arguments', action='store_true',
                        help='show the launch arguments of the file and exit')
    options = parser.parse_intermixed_args(argv)
    arguments = [w for w in options.words if ':=' in w]
    try:
        description = launcher.LaunchDescription(
            launch_file([w for w in options.words if ':=' not in w]))
        if options.show_args:
            print(description.format_arguments())
            return 0
        if options.dry_run:
            # The params files stay, so that the printed command lines can be run by hand: in
            # one folder ($SMOG_LAUNCH_PARAMS_DIR, or a new one), not a file each in /tmp.
            kept = os.environ.get(PARAMS_DIR_ENV) or tempfile.mkdtemp(prefix='smog_launch_')
            print(launcher.format_specs(description.resolve(arguments, params_dir=kept)))
            return 0
    except launcher.LaunchError as exc:
        print(f'{ERROR}{exc}', file=sys.stderr)
        return 2
    # The nodes' parameter files in one folder per run, removed with it; a supervisor that
    # may have to SIGKILL this process names the folder ($SMOG_LAUNCH_PARAMS_DIR) and removes
    # it itself.
    given = os.environ.get(PARAMS_DIR_ENV)
    params_dir = given or tempfile.mkdtemp(prefix='smog_launch_')
    try:
        try:
            arguments = with_keystore(description, arguments, params_dir)
            specs = description.resolve(arguments, params_dir=params_dir)
        except launcher.LaunchError as exc:
            print(f'{ERROR}{exc}', file=sys.stderr)
            return 2
        # The nodes would refuse these one by one at their start: say each once, start none.
        refused = preflight.problems(specs)
        for line in refused:
            print(f'{ERROR}{line}', file=sys.stderr)
        if refused:
            return 2
        return launcher.run(specs)
    finally:
        if not given:
            shutil.rmtree(params_dir, ignore_errors=True)


if __name__ == '__main__':
    sys.exit(main())
