"""Start-up hook of the `mnn train` subprocesses of tests/train_events.py.

Python imports this module by itself (as ``sitecustomize``) in every process
whose PYTHONPATH starts with this folder, so also in the ranks a launcher
starts. Without MNN_TEST_EVENTS in the environment it does nothing.

With MNN_TEST_EVENTS=NAME and MNN_TEST_AT=RANK:N it wraps the trainer's stop
check (``_Trainer.stop_reason``, called before every iteration): when rank
RANK is about to start iteration N + 1 (iteration N done on every rank, its
metrics row written and, at a multiple of checkpoint_every, its checkpoint
saved), that process sends one datagram ``"RANK N PID"`` to the abstract unix
socket NAME. With MNN_TEST_KILL=1 it then kills itself with SIGKILL.
"""

import os


def _install() -> None:
    import signal
    import socket

    from mnn_torch.train import trainer as train

    address = "\0" + os.environ["MNN_TEST_EVENTS"]
    rank, iteration = (int(v) for v in os.environ["MNN_TEST_AT"].split(":"))
    kill = os.environ.get("MNN_TEST_KILL") == "1"
    stop_reason = train._Trainer.stop_reason

    def stop_reason_then_report(self, interrupted):
        why = stop_reason(self, interrupted)
        if why is None and self.comm.rank == rank and self.counters.iteration == iteration:
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
                s.sendto(f"{rank} {iteration} {os.getpid()}".encode(), address)
            if kill:
                os.kill(os.getpid(), signal.SIGKILL)
        return why

    train._Trainer.stop_reason = stop_reason_then_report


if os.environ.get("MNN_TEST_EVENTS"):
    _install()
