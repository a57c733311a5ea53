"""Real-time scheduling: asked for, refused or turned off cleanly, demoted by RLIMIT_RTTIME."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading

import pytest

from snake_hil import scheduling
from snake_hil.scheduling import FIFO, NORMAL, Scheduling, release, request_realtime


@pytest.mark.parametrize("granted", [Scheduling(FIFO, 41), Scheduling(FIFO, 40, demoted=True), Scheduling(NORMAL)])
def test_a_ready_lines_scheduling_reads_back(granted: Scheduling) -> None:
    token = granted.describe()
    assert " " not in token
    back = Scheduling.parse(token)
    assert (back.policy, back.priority, back.demoted) == (granted.policy, granted.priority, granted.demoted)
    assert back.realtime == (granted.policy == FIFO and not granted.demoted)


def test_turned_off_by_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(scheduling.ENVIRONMENT_VARIABLE, "off")
    policy_before = os.sched_getscheduler(0)
    granted = request_realtime(40, "probe")
    assert (granted.policy, granted.reason) == (NORMAL, "SNAKE_HIL_RT=off")
    assert os.sched_getscheduler(0) == policy_before
    release(granted)  # nothing to undo, and it says nothing


def test_outside_the_main_thread_it_keeps_the_normal_policy() -> None:
    got: list[Scheduling] = []
    worker = threading.Thread(target=lambda: got.append(request_realtime(40, "probe")))
    worker.start()
    worker.join()
    assert (got[0].policy, got[0].reason) == (NORMAL, "not in the main thread")


PROBE = """
import json, os, resource, time
from snake_hil import scheduling
granted = scheduling.request_realtime(10, "probe", soft_s=0.05, hard_s=1.0)
out = {"policy": granted.policy, "reason": granted.reason,
       "limit": resource.getrlimit(resource.RLIMIT_RTTIME)[0] if granted.policy == "SCHED_FIFO" else None}
if granted.policy == "SCHED_FIFO":
    spin_until = time.process_time() + 0.4  # CPU time without blocking: past the 0.05 s soft limit
    while time.process_time() < spin_until and not granted.demoted:
        pass
    out["demoted"] = granted.demoted
    out["policy_after"] = os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK
    scheduling.release(granted)
    out["limit_after"] = resource.getrlimit(resource.RLIMIT_RTTIME)[0]
print(json.dumps(out))
"""


def test_a_real_time_thread_that_never_blocks_is_demoted_not_left_spinning() -> None:
    env = {k: v for k, v in os.environ.items() if k != scheduling.ENVIRONMENT_VARIABLE}
    done = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env, check=True)
    out = json.loads(done.stdout.strip().splitlines()[-1])
    if out["policy"] != FIFO:
        assert out["reason"]  # refused (not root, no CAP_SYS_NICE): said why
        pytest.skip(f"SCHED_FIFO not permitted here ({out['reason']})")
    assert out["limit"] == 50_000  # RLIMIT_RTTIME armed before the policy [us]
    assert out["demoted"] is True  # SIGXCPU at the soft limit
    assert out["policy_after"] == os.SCHED_OTHER
    assert out["limit_after"] != 50_000  # released: the limit there was before
    assert "RLIMIT_RTTIME" in done.stderr  # the demotion is logged



def test_a_wall_clock_loop_runs_with_what_exists_frozen_out_of_the_collector() -> None:
    """A full collection walked every object (over 100 ms with the simulator loaded) 4.5 s into a
    CAN HIL run, and every drive's heartbeat consumer stopped it. Inside collector_frozen what
    existed is frozen (a later collection does not walk it); afterwards it is not."""
    import gc

    from snake_hil.scheduling import collector_frozen

    before = gc.get_freeze_count()
    kept: list[list[int]] = [[] for _ in range(1000)]  # tracked by the collector
    with collector_frozen():
        assert gc.get_freeze_count() >= before + len(kept)
        assert all(o is not kept[0] for o in gc.get_objects())  # frozen: outside every generation
    assert gc.get_freeze_count() == before
    with collector_frozen(enabled=False):
        assert gc.get_freeze_count() == before
    del kept
