"""Start and stop ArduPilot Copter SITL instances for tests.

The binary is a setting, never assumed: $SMOG_SITL_BINARY, else ../shared/sitl/arducopter
next to the repository (the prebuilt copy described in shared/sitl/README.md), else
arducopter on PATH. Its default
parameters are copter.parm beside the binary, or $SMOG_SITL_DEFAULTS.

Instance i listens on loopback TCP 5760 + 10 i (SERIAL0), 5762 + 10 i (SERIAL1) and
5763 + 10 i (SERIAL2) and has MAV_SYSID i + 1. SITL boots only once a client connects to
SERIAL0, and opens SERIAL1 and SERIAL2 then. Each instance runs in its own temporary
working directory (it writes eeprom.bin and logs there) and its own process group, so a
test can SIGSTOP it to cut the link and a teardown can always kill it.
"""
from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

from smog_drone_sim.sitl import DEFAULT_ORIGIN
from smog_drone_sim.sitl import command as sitl_command
from smog_drone_sim.sitl import find_binary as product_find_binary

__all__ = ['CMAC', 'Sitl', 'find_binary', 'free_instances', 'require_binary']

REPO_ROOT = Path(__file__).resolve().parent.parent
DEFAULT_BINARY = REPO_ROOT.parent / 'shared' / 'sitl' / 'arducopter'
# ArduPilot's default SITL home (Canberra Model Aircraft Club): lat, lon, alt AMSL, yaw.
CMAC = (*DEFAULT_ORIGIN, 0.0)


def find_binary() -> tuple[Path | None, str]:
    """(binary, '') if a runnable SITL binary is configured, else (None, why not): the
    product's lookup ($SMOG_SITL_BINARY, then PATH), with the bundled test copy first when
    the variable is unset."""
    given = '' if os.environ.get('SMOG_SITL_BINARY') or not DEFAULT_BINARY.exists() \
        else str(DEFAULT_BINARY)
    try:
        return product_find_binary(given), ''
    except FileNotFoundError as exc:
        return None, f'{exc} (tests also look for {DEFAULT_BINARY})'


def _defaults_for(binary: Path) -> Path | None:
    given = os.environ.get('SMOG_SITL_DEFAULTS')
    path = Path(given) if given else binary.parent / 'copter.parm'
    return path if path.is_file() else None


def require_binary() -> Path:
    """The SITL binary, or pytest.skip with the reason it was not found."""
    import pytest
    binary, why = find_binary()
    if binary is None:
        pytest.skip(why)
    return binary


def _ports(instance: int) -> list[int]:
    return [5760 + 10 * instance + k for k in (0, 2, 3)]


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(('127.0.0.1', port))
        except OSError:
            return False
    return True


def _listening(port: int) -> bool:
    # Read the kernel's table rather than probe: a probe connection would be the client
    # SITL waits for on SERIAL0, and a probe bind could steal the port from SITL.
    want = f':{port:04X}'
    with open('/proc/net/tcp') as f:
        return any(cols[1].endswith(want) and cols[3] == '0A'
                   for cols in (line.split() for line in list(f)[1:]))


def free_instances(count: int, candidates=range(5, 40)) -> list[int]:
    """`count` instance numbers whose TCP ports are free now (racy, but keeps parallel
    test sessions on one machine apart in practice)."""
    found = [i for i in candidates if all(_port_free(p) for p in _ports(i))][:count]
    if len(found) < count:
        raise RuntimeError(f'only {len(found)} free SITL instance slots in {candidates}')
    return found


class Sitl:
    """One arducopter SITL process: `with Sitl(5, home=...) as sitl: sitl.url()`."""

    def __init__(self, instance: int, home=CMAC, speedup: float = 10.0, model: str = '+',
                 binary: Path | None = None):
        self.instance = int(instance)
        self.home = tuple(float(v) for v in home)
        if len(self.home) == 3:
            self.home += (0.0,)
        self.speedup = speedup
        self.model = model
        self.binary = Path(binary) if binary else require_binary()
        self.proc: subprocess.Popen | None = None
        self.workdir: Path | None = None

    @property
    def sysid(self) -> int:
        return self.instance + 1

    def port(self, serial: int = 0) -> int:
        return 5760 + 10 * self.instance + {0: 0, 1: 2, 2: 3}[serial]

    def url(self, serial: int = 0) -> str:
        return f'tcp:127.0.0.1:{self.port(serial)}'

    def start(self, ready_timeout_s: float = 20.0) -> Sitl:
        """Start the process and return once SERIAL0 accepts connections (the vehicle boots
        when the first client connects there)."""
        busy = [p for p in _ports(self.instance) if not _port_free(p)]
        if busy:
            raise RuntimeError(f'SITL instance {self.instance}: ports {busy} already in use')
        self.workdir = Path(tempfile.mkdtemp(prefix=f'smog_sitl{self.instance}_'))
        cmd = sitl_command(self.binary, self.instance, self.home, self.speedup, self.model,
                           _defaults_for(self.binary))
        log = open(self.workdir / 'sitl.log', 'wb')
        # Own session: SIGSTOP/SIGKILL reach only this SITL, never the test runner.
        self.proc = subprocess.Popen(cmd, cwd=self.workdir, stdin=subprocess.DEVNULL,
                                     stdout=log, stderr=subprocess.STDOUT,
                                     start_new_session=True)
        log.close()
        deadline = time.monotonic() + ready_timeout_s
        while not _listening(self.port(0)):
            if self.proc.poll() is not None:
                raise RuntimeError(f'SITL exited with {self.proc.returncode}: {self.log_tail()}')
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f'SITL instance {self.instance} did not listen on '
                                   f'{self.port(0)} within {ready_timeout_s} s')
            time.sleep(0.05)
        return self

    def log_tail(self, n: int = 2000) -> str:
        try:
            return (self.workdir / 'sitl.log').read_bytes()[-n:].decode(errors='replace')
        except (OSError, TypeError):
            return ''

    def pause(self):
        """SIGSTOP: the vehicle goes silent (and its simulated time stops) until resume()."""
        os.killpg(self.proc.pid, signal.SIGSTOP)

    def resume(self):
        os.killpg(self.proc.pid, signal.SIGCONT)

    def stop(self):
        """Kill the process (even when stopped) and remove its working directory."""
        if self.proc is not None and self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self.proc.wait(timeout=10)
        self.proc = None
        if self.workdir is not None:
            shutil.rmtree(self.workdir, ignore_errors=True)
            self.workdir = None

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
