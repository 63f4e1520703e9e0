"""sitl: run one ArduPilot Copter SITL instance as a mission drone's vehicle (vehicle:=sitl).

    sitl --instance I [--binary PATH] [--map-origin LAT,LON,ALT] [--home-cell C] [--speedup N]

The binary is a setting: --binary, else $SMOG_SITL_BINARY, else `arducopter` on PATH (from
ArduPilot's `./waf copter`: build/sitl/bin/arducopter). Instance I listens on TCP 5760+10I
(SERIAL0), 5762+10I and 5763+10I, has MAV_SYSID I+1 and starts at the centre of map cell
--home-cell (default: I), so that drones of one map start apart. It runs in its own working
directory (eeprom.bin, logs; ~/.cache/smog/sitl<I>) with the parameters wiped (-w) and
ArduPilot's copter.parm defaults (--defaults, else copter.parm beside the binary). The process
replaces this one (exec), so the launch runner's signals reach ArduPilot itself.
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
from pathlib import Path

from smog_common.grid import Grid

from .geo import enu_to_geodetic

# ArduPilot's default SITL home (CMAC, Canberra), as the map's SW corner: lat, lon, alt AMSL.
DEFAULT_ORIGIN = (-35.363261, 149.165230, 584.0)


def find_binary(given: str = '') -> Path:
    """The arducopter binary, from the setting, the environment or PATH; a clear error."""
    for candidate, source in ((given, '--binary'), (os.environ.get('SMOG_SITL_BINARY', ''),
                                                    '$SMOG_SITL_BINARY')):
        if candidate:
            path = Path(candidate)
            if not (path.is_file() and os.access(path, os.X_OK)):
                raise FileNotFoundError(f'{source} {candidate}: not an executable file')
            return path
    found = shutil.which('arducopter')
    if found is None:
        raise FileNotFoundError('no ArduPilot SITL: give --binary (launch argument '
                                'sitl_binary), set $SMOG_SITL_BINARY, or put arducopter on PATH')
    return Path(found)


def home_of(origin, grid: Grid, cell: int) -> tuple[float, float, float, float]:
    """SITL --home (lat, lon, alt, yaw) at the centre of a map cell."""
    e, n = grid.centre(cell)
    lat, lon, alt = enu_to_geodetic(tuple(origin), e, n, 0.0)
    return float(lat), float(lon), float(alt), 0.0


def command(binary: Path, instance: int, home, speedup: float = 10.0, model: str = '+',
            defaults: Path | None = None) -> list[str]:
    """The arducopter command line of one instance (README of ArduPilot's SITL)."""
    cmd = [str(binary), '--model', model, '--speedup', f'{speedup:g}', '-I', str(instance),
           '--sysid', str(instance + 1), '--home', ','.join(f'{v:.8f}' for v in home), '-w']
    if defaults is None and (Path(binary).parent / 'copter.parm').is_file():
        defaults = Path(binary).parent / 'copter.parm'
    if defaults is not None:
        cmd += ['--defaults', str(defaults)]
    return cmd


def _parse(argv):
    p = argparse.ArgumentParser(prog='sitl', description=__doc__.split('\n\n')[0])
    p.add_argument('--instance', type=int, required=True, help='SITL instance I (ports 5760+10I)')
    p.add_argument('--binary', default='', help='arducopter (default: $SMOG_SITL_BINARY, PATH)')
    p.add_argument('--map-origin', default=','.join(map(str, DEFAULT_ORIGIN)),
                   help='the map SW corner LAT,LON,ALT (the bridges\' map_origin)')
    p.add_argument('--home-cell', type=int, default=None, help='start cell (default: I)')
    p.add_argument('--resolution', type=float, default=50.0, help='map cell size, m')
    p.add_argument('--grid-width', type=int, default=10, help='map cells west to east')
    p.add_argument('--grid-height', type=int, default=10, help='map cells south to north')
    p.add_argument('--speedup', type=float, default=10.0, help='simulated s per wall s')
    p.add_argument('--model', default='+', help='SITL frame model')
    p.add_argument('--defaults', default=None, help='parameter defaults file (copter.parm)')
    p.add_argument('--workdir', default='', help='working directory (default: '
                   '~/.cache/smog/sitl<I>)')
    args, _ = p.parse_known_args(argv)  # tolerate --ros-args from a launch `node`
    return p, args


def main(argv=None) -> int:
    p, args = _parse(sys.argv[1:] if argv is None else argv)
    try:
        origin = [float(v) for v in args.map_origin.replace(' ', '').strip('[]').split(',')]
        if len(origin) != 3:
            raise ValueError(f'--map-origin needs LAT,LON,ALT, got {args.map_origin!r}')
        binary = find_binary(args.binary)
        grid = Grid(args.grid_width, args.grid_height, args.resolution)
        cell = args.instance if args.home_cell is None else args.home_cell
        home = home_of(origin, grid, cell % grid.n)
    except (ValueError, FileNotFoundError) as e:
        p.exit(2, f'sitl: {e}\n')
    # One folder per instance, reused: -w wipes its parameters, and an exec leaves no one to
    # clean up a fresh folder per run.
    cache = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    workdir = args.workdir or os.path.join(cache, 'smog', f'sitl{args.instance}')
    os.makedirs(workdir, exist_ok=True)
    os.chdir(workdir)
    cmd = command(binary, args.instance, home, args.speedup, args.model,
                  Path(args.defaults) if args.defaults else None)
    print(f'sitl: instance {args.instance} in {workdir}: {" ".join(cmd)}', flush=True)
    os.execv(cmd[0], cmd)


if __name__ == '__main__':
    raise SystemExit(main())
