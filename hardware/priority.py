"""The loop and the devices it reads go before the web server and a browser on a shared machine.

On Linux a nice value belongs to a thread and is inherited by the threads it starts, so every thread of
the process is set (numpy's BLAS threads start at import, before the process can ask), and a process
sets its own before it starts its busy thread. Raising a priority (a negative nice
value) needs root or CAP_SYS_NICE (or an RLIMIT_NICE that allows it); without it the process runs at the
default priority and says so once.
"""

from __future__ import annotations

import contextlib
import logging
import os
from pathlib import Path

log = logging.getLogger(__name__)

_refused: set[int] = set()  # nice values already refused (said once per process)


def set_nice(nice: int, pid: int = 0, *, what: str = "this process") -> bool:
    """Give every thread of `pid` (0: this process) the nice value `nice`; False when the system refuses.

    Threads a process starts afterwards inherit it from the thread that starts them."""
    pid = pid or os.getpid()
    try:
        tids = [int(t.name) for t in Path(f"/proc/{pid}/task").iterdir()]
    except OSError:  # no /proc: the process (its main thread) alone
        tids = [pid]
    try:
        for tid in tids:
            with contextlib.suppress(ProcessLookupError):  # a thread that has ended meanwhile
                os.setpriority(os.PRIO_PROCESS, tid, nice)
    except PermissionError:
        if nice not in _refused:
            _refused.add(nice)
            log.warning("could not give %s nice %d (a raised priority needs root or CAP_SYS_NICE): it runs "
                        "at the default priority, and under load the loop answers later", what, nice)
        return False
    return True

