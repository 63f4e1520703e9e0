"""Rewrite the build machine's include paths baked into the ROS wheels' CMake exports.

The Jazzy wheels were built under /opt/python/cp311-cp311; their exported targets name
that interpreter's include dir and numpy's, so any rosidl_generate_interfaces package fails
to configure here ("includes non-existent path"). Point them at this interpreter's.
"""
import sys
import sysconfig
from pathlib import Path

import numpy

BUILT_PY_INCLUDE = '/opt/python/cp311-cp311/include/python3.11'
BUILT_NUMPY_INCLUDE = '/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include'


def main(venv: str) -> int:
    replacements = {
        BUILT_NUMPY_INCLUDE: numpy.get_include(),
        BUILT_PY_INCLUDE: sysconfig.get_paths()['include'],
    }
    mended = 0
    for path in Path(venv, 'share').glob('*/cmake/*.cmake'):
        text = path.read_text()
        if '/opt/python/cp311-cp311' not in text:
            continue
        for old, new in replacements.items():  # numpy first: it contains the other prefix
            text = text.replace(old, new)
        path.write_text(text)
        mended += 1
    left = [p for p in Path(venv, 'share').glob('*/cmake/*.cmake')
            if '/opt/python/cp311-cp311' in p.read_text()]
    if left:
        print(f'mend_wheels: build-machine paths remain in {left[0]}', file=sys.stderr)
        return 1
    if not Path(replacements[BUILT_PY_INCLUDE], 'Python.h').is_file():
        print(f'mend_wheels: no Python.h under {replacements[BUILT_PY_INCLUDE]} '
              '(install the Python 3.11 headers)', file=sys.stderr)
        return 1
    print(f'setup: mended {mended} CMake files of the ROS wheels')
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv[1]))
