"""Supervision: start the processes, stream their output, shut down as launch's ExecuteLocal does.

Each process runs in a session of its own, its stdout and stderr streamed line by line as
``[name-N] line``; SIGINT/SIGTERM/SIGHUP or the exit of a required process shut all down:
SIGINT, then SIGTERM and SIGKILL after each process's timeouts.

One addition to launch's rules (ours only; `ros2 launch` has no such rule): a process that
exits non-zero on its own after writing a FATAL line (ROS 2's console format, ``[FATAL] [``)
has failed to start, and ends the launch with status 1, whether it is required or not. That
is how the supervisor knows a death belongs to start-up without a view of the mission: smog's
nodes write ``[FATAL] [<Node>]: <why>`` and exit 1 exactly when they cannot be constructed
(smog_common/spin.py: bad parameters or files), before they take part in it; a mission would
otherwise fly on without the node, which will fail the same way if started again. A death
without a FATAL line (a crash, a kill, a lost link) keeps launch's semantics: fatal only for
a required process, and respawned when asked. The launch's log then says
``[ERROR] [launch]: process[<name>] failed: <the FATAL line>`` (FAILED reads it back).

A required process with respawn (the assimilator with a journal) that dies is respawned while
its retries last, and ends the launch when it finishes (exit 0) or its retries are spent;
`ros2 launch` runs both handlers and its shutdown wins, so there a crash ends the mission.
"""
from __future__ import annotations

import datetime
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterable
from typing import Optional

from .actions import ProcessSpec, remove_params_files

_POLL_S = 0.05

# A FATAL line of ROS 2's console format (rcutils, and smog_common/spin.py), maybe coloured.
_COLOUR = re.compile(r'\x1b\[[0-9;]*m')
_FATAL = re.compile(r'\[FATAL\] \[')
# The launch's line for a process that failed to start: the mission runner reads it back.
FAILED = re.compile(r'\[ERROR\] \[launch\]: process\[(?P<name>[^\]]+)\] failed: (?P<why>.*)$')


def _die_with_us():
    """Return a preexec_fn that has the kernel SIGKILL the child if the runner dies.

    Children live in sessions of their own (see _Supervisor.start), so a SIGKILL of the
    runner's process group no longer reaches them; this keeps them from being orphaned then.
    Linux only; elsewhere None.
    """
    if not sys.platform.startswith('linux'):
        return None
    import ctypes
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    parent, pr_set_pdeathsig = os.getpid(), 1

    def preexec():
        prctl(pr_set_pdeathsig, signal.SIGKILL)
        if os.getppid() != parent:   # the runner died before prctl: die now
            os._exit(1)
    return preexec


# (stdout to screen, stdout to log, stderr to screen, stderr to log), as launch.logging's
# get_output_loggers() routes each output mode.
_ROUTES = {'screen': (True, False, True, False), 'log': (False, True, True, True),
           'both': (True, True, True, True)}


class _Running:
    def __init__(self, spec: ProcessSpec):
        self.spec = spec
        self.popen: Optional[subprocess.Popen] = None
        self.readers: list[threading.Thread] = []
        self.sigint_at: Optional[float] = None
        self.term_sent = self.kill_sent = False
        self.respawns = 0
        self.respawn_at: Optional[float] = None
        self.fatal: Optional[str] = None      # its first FATAL line since it started


class _Supervisor:
    def __init__(self, specs: list[ProcessSpec], out, err):
        self.procs = [_Running(s) for s in specs]
        self.out, self.err = out, err
        self.lock = threading.Lock()
        self.shutting_down = False
        self.failed = False
        self.signals: list[int] = []
        self.interrupted = False
        self.log_file = None
        self.preexec = _die_with_us()

    def write(self, stream, text: str):
        with self.lock:
            if stream is not None:
                stream.write(text + '\n')
                stream.flush()

    def log(self, level: str, who: str, message: str):
        text = f'[{level}] [{who}]: {message}'
        self.write(self.err, text)
        if self.log_file is not None:
            self.write(self.log_file, text)

    def open_log(self):
        # Only when a process logs to file; the directory launch would use.
        base = os.environ.get('ROS_LOG_DIR') or os.path.join(
            os.environ.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros'), 'log')
        stamp = datetime.datetime.now().strftime('%Y-%m-%d-%H-%M-%S-%f')
        directory = os.path.join(base, f'{stamp}-{socket.gethostname()}-{os.getpid()}')
        os.makedirs(directory, exist_ok=True)
        self.log_file = open(os.path.join(directory, 'launch.log'), 'a')
        self.log('INFO', 'launch', f'All log files can be found below {directory}')

    def pump(self, pipe, r: _Running, screen, to_log: bool):
        with pipe:
            for raw in iter(pipe.readline, b''):
                line = raw.decode(errors='replace').rstrip(os.linesep)
                if r.fatal is None and _FATAL.match(_COLOUR.sub('', line)):
                    r.fatal = _COLOUR.sub('', line)
                text = f'[{r.spec.name}] {line}'
                self.write(screen, text)
                if to_log:
                    self.write(self.log_file, text)

    def start(self, r: _Running):
        spec = r.spec
        try:
            # Own session: a terminal's Ctrl-C reaches only us, and we forward it once, so
            # a node never sees two SIGINTs; and a signal to the group reaches its children.
            # (The preexec_fn only calls prctl, so forking with reader threads running is safe.)
            r.popen = subprocess.Popen(spec.cmd, env=spec.env, cwd=spec.cwd,
                                       stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                       stderr=subprocess.PIPE, start_new_session=True,
                                       preexec_fn=self.preexec)
        except OSError as exc:
            self.log('ERROR', spec.name, f'cannot start {spec.cmd[0]}: {exc}')
            self.failed = True
            self.shutdown()
            return
        r.sigint_at, r.term_sent, r.kill_sent, r.fatal = None, False, False, None
        self.log('INFO', spec.name, f'process started with pid [{r.popen.pid}]')
        out_screen, out_log, err_screen, err_log = _ROUTES[spec.output]
        r.readers = [
            threading.Thread(target=self.pump, daemon=True, args=(
                r.popen.stdout, r, self.out if out_screen else None, out_log)),
            threading.Thread(target=self.pump, daemon=True, args=(
                r.popen.stderr, r, self.err if err_screen else None, err_log))]
        for reader in r.readers:
            reader.start()

    def send(self, r: _Running, sig: int):
        try:
            os.killpg(r.popen.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def shutdown(self):
        if self.shutting_down:
            return
        self.shutting_down = True
        now = time.monotonic()
        for r in self.procs:
            r.respawn_at = None
            if r.popen is not None and r.popen.poll() is None:
                self.log('INFO', r.spec.name,
                         f"sending signal 'SIGINT' to process[{r.spec.name}]")
                self.send(r, signal.SIGINT)
                r.sigint_at = now

    def escalate(self, r: _Running, now: float):
        if r.sigint_at is None:
            return
        spec, waited = r.spec, now - r.sigint_at
        message = "process[{}] failed to terminate '{:g}' seconds after receiving '{}', " \
                  "escalating to '{}'"
        if not r.term_sent and waited >= spec.sigterm_timeout:
            self.log('ERROR', spec.name, message.format(spec.name, spec.sigterm_timeout,
                                                        'SIGINT', 'SIGTERM'))
            self.send(r, signal.SIGTERM)
            r.term_sent = True
        total = spec.sigterm_timeout + spec.sigkill_timeout
        if not r.kill_sent and waited >= total:
            self.log('ERROR', spec.name, message.format(spec.name, total, 'SIGTERM', 'SIGKILL'))
            self.send(r, signal.SIGKILL)
            r.kill_sent = True

    def exited(self, r: _Running, code: int):
        spec, pid = r.spec, r.popen.pid
        for reader in r.readers:  # the last lines come before the exit notice, as in launch
            reader.join(timeout=1.0)
        r.popen = None
        if code == 0:
            self.log('INFO', spec.name, f'process has finished cleanly [pid {pid}]')
        else:
            self.log('ERROR', spec.name, f'process has died [pid {pid}, exit code {code}, '
                                         f"cmd '{' '.join(spec.cmd)}'].")
        # A failure is a required process failing (for good: not respawned), a process
        # failing to start (see the module's docstring), or any process not ending cleanly on
        # our SIGINT. Another process dying on its own is logged only, as ros2 launch does:
        # the mission copes with a lost drone.
        clean = code == 0 or (r.sigint_at is not None and not r.term_sent
                              and code in (-signal.SIGINT, 128 + signal.SIGINT))
        failed_to_start = code != 0 and r.sigint_at is None and r.fatal is not None
        respawn = (spec.respawn and not failed_to_start and not self.shutting_down
                   and not (spec.required and code == 0)
                   and (spec.respawn_max_retries < 0 or r.respawns < spec.respawn_max_retries))
        if not clean and not respawn and (spec.required or r.sigint_at is not None
                                          or failed_to_start):
            self.failed = True
        if failed_to_start:
            self.log('ERROR', 'launch', f'process[{spec.name}] failed: {r.fatal}')
        if respawn:
            r.respawns += 1
            r.respawn_at = time.monotonic() + spec.respawn_delay
        elif not self.shutting_down and (failed_to_start or spec.required):
            why = 'failed to start' if failed_to_start else 'was required'
            self.log('INFO', 'launch',
                     f'process[{spec.name}] {why}: shutting down launched system')
            self.shutdown()

    def on_signal(self, signum, frame):
        self.signals.append(signum)  # handled in the loop, outside the signal handler

    def handle_signals(self):
        while self.signals:
            signum = self.signals.pop(0)
            name = signal.Signals(signum).name
            if self.interrupted:
                self.log('WARNING', 'launch', f'user interrupted with {name} again, ignoring...')
                continue
            self.interrupted = True
            self.log('WARNING', 'launch', 'user interrupted with ctrl-c (SIGINT)'
                     if signum == signal.SIGINT else f'received {name}, shutting down')
            self.shutdown()

    def tick(self) -> bool:
        """One round: reap, escalate, respawn. False once nothing runs or waits to respawn."""
        self.handle_signals()
        now, busy = time.monotonic(), False
        for r in self.procs:
            if r.popen is not None:
                code = r.popen.poll()
                if code is None:
                    self.escalate(r, now)
                    busy = True
                    continue
                self.exited(r, code)
            if r.respawn_at is not None and not self.shutting_down:
                if time.monotonic() >= r.respawn_at:
                    r.respawn_at = None
                    self.start(r)
                busy = True
        return busy

    def run(self, handle_signals: bool) -> int:
        previous = {}
        if handle_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
                previous[sig] = signal.signal(sig, self.on_signal)
        try:
            if any(_ROUTES[r.spec.output][1] for r in self.procs):
                self.open_log()
            for r in self.procs:
                self.handle_signals()
                if self.shutting_down:
                    break
                self.start(r)
            while self.tick():
                time.sleep(_POLL_S)
        finally:
            for r in self.procs:   # only on an exception: never leave orphans behind
                if r.popen is not None and r.popen.poll() is None:
                    self.send(r, signal.SIGKILL)
                    r.popen.wait()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            if self.log_file is not None:
                self.log_file.close()
            remove_params_files(r.spec for r in self.procs)
        return 1 if self.failed else 0

def run(specs: Iterable[ProcessSpec], *, stdout=None, stderr=None,
        handle_signals: bool = True) -> int:
    """Start ``specs``, stream their output as ``[name-N] line``, and supervise them.

    Ends when every process has exited; SIGINT/SIGTERM/SIGHUP, the exit of a process with
    on_exit: shutdown, or a process failing to start (exiting non-zero after a FATAL line),
    shut all down (SIGINT, then SIGTERM and SIGKILL after the timeouts).
    Returns 1 when a required (on_exit: shutdown) process failed, a process failed to start,
    did not end cleanly on our SIGINT (it needed SIGTERM/SIGKILL, or exited non-zero), or
    could not be started; else 0. A process that is not required dying on its own is logged but, as
    with ros2 launch, does not fail the launch. Removes the params files resolving wrote.
    """
    supervisor = _Supervisor(list(specs), stdout or sys.stdout, stderr or sys.stderr)
    return supervisor.run(handle_signals)
