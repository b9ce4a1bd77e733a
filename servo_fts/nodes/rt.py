# Copyright 2026 servo_fts developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""Real-time scheduling for the loop's processes (driver, controller), as ros2_control_node does.

A 1 kHz loop on a machine whose cores are busy with other work is late whenever the scheduler
prefers that work; SCHED_FIFO lets the loop's threads run as soon as they are ready (other work
runs in between: the loop sleeps most of each period, and the kernel's RT throttling keeps 5 % of
every second for normal tasks). Applied to every thread of the process (the DDS threads carry the
samples), and inherited by threads started later (the executor's).

Needs CAP_SYS_NICE (root, or `rtprio` in /etc/security/limits.conf for a realtime group). Without
it the node runs on the normal scheduler, says so in its log and on /diagnostics, and relies on
the loop's own timing checks (docs/ros.md, "Real time under load").
"""

from __future__ import annotations

import os
from pathlib import Path


def set_realtime(priority: int) -> str:
    """SCHED_FIFO at `priority` (1-98) for every thread of this process; 0 leaves the scheduler alone.

    Returns what is in force, e.g. "SCHED_FIFO 40" or "SCHED_OTHER (SCHED_FIFO 40 not permitted: ...)".
    """
    if priority == 0 or not hasattr(os, "sched_setscheduler"):
        return "SCHED_OTHER"
    param = os.sched_param(priority)
    try:
        tids = [int(t.name) for t in Path("/proc/self/task").iterdir()]
    except OSError:
        tids = [0]
    try:
        for tid in tids:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, param)
            except ProcessLookupError:
                continue  # a thread that ended meanwhile
    except PermissionError as exc:
        for tid in tids:  # all or nothing: one policy for the whole process
            try:
                os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            except (PermissionError, ProcessLookupError):
                pass
        return f"SCHED_OTHER (SCHED_FIFO {priority} not permitted: {exc.strerror}; grant CAP_SYS_NICE or rtprio)"
    return f"SCHED_FIFO {priority}"
