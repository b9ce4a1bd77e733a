"""Safety of the controller process: output limit, NaN/inf measurements, feedback timeout, driver restart."""

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from ros_harness import InProcessDriver, RosHarness, level, speed_rpm, statuses, values
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from servo_fts.nodes.msgs import ERROR, OK

CTRL_DIAG = "servo_fts: controller"


def test_limit_nan_and_timeout_with_a_forged_driver(tmp_path):
    with RosHarness(tmp_path) as h:
        h.start("controller", {"controller_type": "adftsmc2", "setpoint_rpm": 3500.0, "u_limit": 1.2,
                               "feedback_timeout": 0.1, "diagnostics_period_s": 0.1}, installed=False)
        diag = h.client.subscribe("/diagnostics", DiagnosticArray)
        drv = InProcessDriver(h.client)
        drv.wait_connected()
        # 3500 rpm is out of reach with 1.2 V: the output sits at the limit and never beyond.
        drv.run_until(0.5)
        u = [t[2] for t in drv.trace]
        assert max(abs(x) for x in u) <= 1.2 and max(u) == 1.2
        # Non-finite measurements never reach the output.
        for bad in (math.nan, math.inf, -math.inf, math.nan):
            out = drv.step(velocity=bad)
            assert math.isfinite(out) and abs(out) <= 1.2
        # u_limit lowered at runtime: the very next period obeys it.
        assert h.client.set_parameters("/controller", {"u_limit": 0.5})[0].successful
        assert abs(drv.step()) <= 0.5
        assert all(abs(drv.step()) <= 0.5 for _ in range(100))
        # Only NaN for longer than feedback_timeout counts as no feedback: 0 V and ERROR.
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.3:
            out = drv.step(velocity=math.nan)
            time.sleep(0.005)
        assert out == 0.0
        h.client.wait_for(lambda: any(level(s) == ERROR for s in statuses(diag, CTRL_DIAG)), 5, "ERROR")
        # No messages at all: 0 V keeps coming from the controller's timer.
        n = len(drv.commands)
        h.client.wait_for(lambda: len(drv.commands) > n + 5, 5, "timer-published commands")
        assert all(u == 0.0 for u in drv.commands.messages()[n:])
        err = [s for s in statuses(diag, CTRL_DIAG) if level(s) == ERROR][-1]
        assert "no feedback" in err.message and values(err)["u"] == "0"
        # Good feedback again: the controller resumes and reports OK.
        for _ in range(50):
            drv.step()
        assert drv.trace[-1][2] != 0.0
        diag.clear()
        h.client.wait_for(lambda: statuses(diag, CTRL_DIAG) and level(statuses(diag, CTRL_DIAG)[-1]) == OK, 5, "OK")


def test_killed_driver_is_picked_up_again_without_restarting_the_controller(tmp_path):
    with RosHarness(tmp_path) as h:
        ctrl = h.start("controller", {"controller_type": "pi", "setpoint_rpm": 1000.0, "feedback_timeout": 0.1,
                                      "diagnostics_period_s": 0.1}, installed=False)
        drv = h.start("driver", installed=False)
        js = h.client.subscribe("/joint_states", JointState)
        cmd = h.client.subscribe("/voltage_command", Float64, transform=lambda m: m.data)
        diag = h.client.subscribe("/diagnostics", DiagnosticArray)
        reached = lambda: len(js) > 10 and abs(speed_rpm(js.last()) - 1000.0) < 15.0  # noqa: E731
        h.client.wait_for(reached, 30, "1000 rpm", procs=[ctrl, drv])
        drv.kill()  # SIGKILL: a crash, no goodbye
        drv.proc.wait(5)
        t_kill = time.monotonic()
        h.client.wait_for(lambda: any(level(s) == ERROR for s in statuses(diag, CTRL_DIAG)), 5, "ERROR",
                          procs=[ctrl])
        h.client.wait_for(lambda: len([u for t, u in cmd.items() if t > t_kill + 0.2]) > 5, 5, "0 V commands")
        late = [(round(t - t_kill, 3), u) for t, u in cmd.items() if t > t_kill + 0.2 and u != 0.0]
        assert not late, late[:20]
        js.clear()
        drv2 = h.start("driver", installed=False, tag="driver_restarted")
        h.client.wait_for(reached, 30, "1000 rpm again", procs=[ctrl, drv2])
        diag.clear()
        h.client.wait_for(lambda: statuses(diag, CTRL_DIAG) and level(statuses(diag, CTRL_DIAG)[-1]) == OK, 5, "OK")
        assert ctrl.alive()
        assert "feedback restored" in ctrl.output()
