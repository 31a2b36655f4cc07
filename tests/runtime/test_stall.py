"""A stalled runtime says so: paused (SIGSTOP) for a second in wall time, `fieldloop run` logs a
"stall" event naming the deadlines it missed, then runs on."""

import json
import signal
import time

from tests.runtime_process import running_runtime


def test_a_paused_runtime_logs_a_stall_event_and_runs_on(tmp_path):
    report = tmp_path / "runtime.json"
    with running_runtime(tmp_path, "stall-event", "--report", str(report)) as proc:
        time.sleep(0.5)
        proc.send_signal(signal.SIGSTOP)
        time.sleep(1.0)  # 20 deadlines at 20 Hz
        proc.send_signal(signal.SIGCONT)
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=30.0)
    stalls = [e for e in json.loads(report.read_text())["events"] if e["kind"] == "stall"]
    assert stalls, "no stall event after a one-second pause"
    # A loaded machine may also start a little late (a stall of a deadline or two at cycle 0).
    longest = max(stalls, key=lambda e: int(e["detail"].split()[1]))
    assert int(longest["detail"].split()[1]) >= 5, stalls  # about 20; the scheduler decides the exact number
