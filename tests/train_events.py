"""Acting on an `mnn train` subprocess at a chosen point of its run, not after a time.

``Events().env(base, rank, iteration)`` is the environment for the
subprocess: its PYTHONPATH starts with ``train_events_site/``, whose
sitecustomize (imported by every Python process it starts, the launcher's
ranks included) reports on this object's socket when rank ``rank`` is about
to start iteration ``iteration + 1``; with ``kill=True`` that rank then
kills itself with SIGKILL. ``wait(proc)`` blocks until the report comes, or
until ``proc`` exits first (a thread waits on its exit and says so on the same
socket); its timeout only guards against a hang. Linux only (an abstract
unix socket, os.waitid).
"""

from __future__ import annotations

import os
import socket
import subprocess
import threading
import uuid
from pathlib import Path

SITE = Path(__file__).resolve().parent / "train_events_site"
#: seconds after which a wait is a hang (not a performance limit)
HANG_S = 300.0


class Events:
    def __init__(self) -> None:
        self.name = f"mnn-test-{os.getpid()}-{uuid.uuid4().hex}"
        self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self._sock.bind("\0" + self.name)

    def __enter__(self) -> "Events":
        return self

    def __exit__(self, *exc) -> None:
        self._sock.close()

    def env(self, base: dict, rank: int, iteration: int, kill: bool = False) -> dict:
        """``base`` with the hook on PYTHONPATH and the point to report (and kill) at."""
        path = os.pathsep.join([str(SITE), *([base["PYTHONPATH"]] if base.get("PYTHONPATH") else [])])
        return {**base, "PYTHONPATH": path, "MNN_TEST_EVENTS": self.name, "MNN_TEST_AT": f"{rank}:{iteration}",
                "MNN_TEST_KILL": "1" if kill else "0"}

    def wait(self, proc: subprocess.Popen, timeout: float = HANG_S) -> dict:
        """The report {"rank", "iteration", "pid"}; AssertionError (with the
        subprocess's stderr) if ``proc`` exits before sending it."""
        threading.Thread(target=self._say_when_exited, args=(proc.pid,), daemon=True).start()
        self._sock.settimeout(timeout)
        try:
            data = self._sock.recv(256).decode()
        except socket.timeout:
            proc.kill()
            _, err = proc.communicate()
            raise AssertionError(f"no report in {timeout} s (a hang): {err}") from None
        if data == "exited":
            _, err = proc.communicate()
            raise AssertionError(f"the run ended (exit code {proc.returncode}) before the report: {err}")
        rank, iteration, pid = (int(v) for v in data.split())
        return {"rank": rank, "iteration": iteration, "pid": pid}

    def _say_when_exited(self, pid: int) -> None:
        try:
            os.waitid(os.P_PID, pid, os.WEXITED | os.WNOWAIT)  # leaves the child to Popen to reap
        except ChildProcessError:  # already reaped
            return
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
            try:
                s.sendto(b"exited", "\0" + self.name)
            except OSError:  # the test stopped listening
                pass
