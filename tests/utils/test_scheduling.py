"""Real-time threads left by the video encoder are switched back to normal scheduling."""

import os
import sys
import threading

import pytest

from lerobot_lvtg.utils.commands import run_command
from lerobot_lvtg.utils.scheduling import REALTIME_POLICIES, demote_realtime_threads

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="Linux scheduling API")


def _can_go_realtime() -> bool:
    """Whether this process may set SCHED_FIFO (root or CAP_SYS_NICE); probed on a throwaway thread."""
    allowed = []

    def probe():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            allowed.append(True)
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except PermissionError:
            allowed.append(False)

    thread = threading.Thread(target=probe)
    thread.start()
    thread.join()
    return allowed[0]


needs_realtime = pytest.mark.skipif(not _can_go_realtime(), reason="needs permission to set SCHED_FIFO")


@needs_realtime
def test_a_realtime_thread_is_switched_back_to_normal_scheduling():
    ready, done = threading.Event(), threading.Event()
    native = []

    def realtime_worker():
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))
        native.append(threading.get_native_id())
        ready.set()
        done.wait(10)

    thread = threading.Thread(target=realtime_worker)
    thread.start()
    try:
        ready.wait(10)
        assert os.sched_getscheduler(native[0]) == os.SCHED_FIFO
        assert demote_realtime_threads() >= 1
        assert os.sched_getscheduler(native[0]) == os.SCHED_OTHER
        assert os.sched_getparam(native[0]).sched_priority == 0
        assert demote_realtime_threads() == 0  # nothing left to switch
    finally:
        done.set()
        thread.join()


@needs_realtime
def test_a_command_started_from_a_realtime_thread_runs_with_normal_scheduling(tmp_path):
    """A child inherits its parent thread's policy: `run_command` starts it from a normal thread."""
    policies = []

    def launch_from_realtime_thread():
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(5))
        probe = "import os; print('policy', os.sched_getscheduler(0))"
        run_command([sys.executable, "-c", probe], tmp_path / "log.txt")
        policies.append(os.sched_getscheduler(0))

    thread = threading.Thread(target=launch_from_realtime_thread)
    thread.start()
    thread.join()
    assert f"policy {os.SCHED_OTHER}" in (tmp_path / "log.txt").read_text()
    assert policies == [os.SCHED_OTHER]


@needs_realtime
def test_writing_a_video_dataset_leaves_no_realtime_thread(tmp_path, monkeypatch):
    """LeRobot's default encoder (SVT-AV1) switches threads to SCHED_FIFO when run as root; the synthetic
    dataset builder switches them back after every episode."""
    from lerobot_lvtg.datasets import synthetic

    demoted = []

    def counting_demote():
        demoted.append(demote_realtime_threads())
        return demoted[-1]

    monkeypatch.setattr(synthetic, "demote_realtime_threads", counting_demote)
    spec = synthetic.SyntheticLVTGSpec(num_episodes=2, episode_length=4)
    synthetic.build_synthetic_dataset(tmp_path / "dataset", spec)
    if not any(demoted):
        pytest.skip("this encoder left no real-time thread to switch back")
    assert len(demoted) == 2  # after each episode
    realtime = [
        tid
        for tid in map(int, os.listdir("/proc/self/task"))
        if os.sched_getscheduler(tid) in REALTIME_POLICIES
    ]
    assert realtime == []
