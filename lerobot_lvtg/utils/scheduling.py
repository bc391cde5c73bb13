"""Undo the real-time scheduling that LeRobot's default video encoder leaves behind.

Run as root on Linux, SVT-AV1 (`libsvtav1`, LeRobot's default `vcodec`) switches the thread that opens an
encoder, and every encoder thread it starts, to SCHED_FIFO at priority 99. The calling thread keeps that
policy after the episode is encoded, and every process started from it inherits it: a training launched
after a dataset was written runs real-time and starves everything else on the machine (on 2 cores, the
other jobs and the shell stall; on a robot computer, the control loop). The commands that write videos
demote their threads back to SCHED_OTHER after each episode, and the subprocess runner does so before it
starts a command.
"""

from __future__ import annotations

import os
from pathlib import Path

REALTIME_POLICIES = tuple(getattr(os, name) for name in ("SCHED_FIFO", "SCHED_RR") if hasattr(os, name))


def demote_realtime_threads() -> int:
    """Switch every SCHED_FIFO / SCHED_RR thread of this process back to SCHED_OTHER (priority 0) and
    return how many were switched; 0 where the platform has no per-thread scheduling policies."""
    if not REALTIME_POLICIES or not hasattr(os, "sched_getscheduler"):
        return 0
    try:
        thread_ids = [int(entry.name) for entry in Path("/proc/self/task").iterdir()]
    except OSError:
        return 0
    demoted = 0
    for tid in thread_ids:
        try:  # on Linux a thread id names that one thread
            if os.sched_getscheduler(tid) in REALTIME_POLICIES:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
                demoted += 1
        except OSError:  # the thread ended meanwhile
            continue
    return demoted
