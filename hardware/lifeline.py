"""Children of the station end with it, however it ends.

A station killed with SIGKILL runs no cleanup, and its virtual devices once kept running with init as
their parent, one of them stuck in a pty write. So every child (the virtual devices here, the 3D view
and the control process in `app/`) watches a pipe whose other end only the station holds: the kernel
closes that end when the station dies, by any signal, and the child then ends itself. A SIGTERM ends a
child within `GRACE_S` whatever it is doing: its handler may ask the main loop to finish cleanly, and
an alarm ends the process if the loop does not.

Linux's parent-death signal (`PR_SET_PDEATHSIG`) is not used: it fires when the *thread* that started
the child ends, and the station starts children from threads that may end before it does.
"""

from __future__ import annotations

import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
import threading
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

GRACE_S = 1.0  # a SIGTERM or the station's death ends a child within this long


_WATCHED = False  # this process is the station's child: the station, not a terminal's Ctrl-C, ends it


def watch_parent(*, fd: int | None = None, grace_s: float = GRACE_S) -> threading.Thread:
    """Start a daemon thread that ends this process when its parent's end of a pipe closes.

    `fd`: the read end of a pipe the parent holds open (a `Popen` child's stdin); None for a
    `multiprocessing` child, which watches the sentinel multiprocessing gives it. When the pipe closes
    the process gets SIGTERM (its handler, if any, cleans up) and, `grace_s` later, `os._exit`.

    The child also ignores SIGINT from then on: a Ctrl-C at the terminal goes to the whole foreground
    process group, and a child that took it would die under the station's feet (the control process
    with its last samples, a device with its pty) while the station is still stopping them in order."""
    global _WATCHED
    _WATCHED = True
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    if fd is None:
        parent = multiprocessing.parent_process()
        if parent is None:
            raise RuntimeError("watch_parent() without fd needs a multiprocessing child")
        sentinel = parent.sentinel

        def wait() -> None:
            multiprocessing.connection.wait([sentinel])
    else:
        def wait() -> None:
            while True:
                try:
                    if not os.read(fd, 4096):
                        return  # EOF: nobody holds the write end any more
                except InterruptedError:
                    continue
                except OSError:
                    return

    def run() -> None:
        wait()
        log.warning("the station is gone: ending process %d", os.getpid())
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(grace_s)
        os._exit(1)  # the SIGTERM handler did not end the process in time

    thread = threading.Thread(target=run, name="lifeline", daemon=True)
    thread.start()
    return thread


def on_sigterm(stop: Callable[[], None], *, grace_s: float = GRACE_S) -> None:
    """Install SIGTERM and SIGINT handlers that call `stop()` and end the process `grace_s` later at most
    (SIGINT only in a process not watching the station: `watch_parent`).

    `stop` should only ask (set a flag the main loop checks): it runs in the signal handler. The alarm's
    default action ends the process even if the main loop never gets back to the flag."""

    def handler(signum: int, _frame: object) -> None:
        stop()
        signal.setitimer(signal.ITIMER_REAL, grace_s)  # SIGALRM's default action ends the process

    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    signal.signal(signal.SIGTERM, handler)
    if not _WATCHED:  # run by hand, Ctrl-C ends it; the station's child is ended by the station (above)
        signal.signal(signal.SIGINT, handler)
