"""A ROS domain of its own for a process and the nodes it starts (they inherit ROS_DOMAIN_ID).

ROS 2 derives the DDS ports from the domain id, and Fast DDS on Linux takes ids 0-101; 0 is
every ROS install's default, so smog leaves it to others. Ids picked from the pid meet one
time in a hundred, and two missions on one domain hear each other's states. So each id in
use is held by an flock on a file of its own: exclusive among smog's processes on this
machine, and freed by the kernel when its holder ends, however it ends.
"""
from __future__ import annotations

import fcntl
import os
import tempfile

FIRST, LAST = 1, 101
_held: dict[int, object] = {}   # domain -> its open lock file (the lock lives with it)


def claim_domain(lock_dir: str | None = None) -> int:
    """A domain id no other live smog process holds, held by this one from now on (the same
    id again if it holds one). RuntimeError if all are taken."""
    if _held:
        return next(iter(_held))
    lock_dir = lock_dir or tempfile.gettempdir()
    span = LAST - FIRST + 1
    for i in range(span):
        domain = FIRST + (os.getpid() + i) % span   # spread: most first tries are free
        f = open(os.path.join(lock_dir, f'smog_ros_domain_{domain}.lock'), 'a')
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            continue
        _held[domain] = f
        return domain
    raise RuntimeError(f'every ROS domain {FIRST}-{LAST} is held by another smog process on '
                       f'this machine (locks in {lock_dir}): set ROS_DOMAIN_ID yourself')
