"""After a stall the runtime comes back bumplessly: the boiler plant's watchdog has driven the
firing rate to its safe value while the runtime was away, and the runtime's first moves after
it start from that position and stay within du_max a cycle.

Real parts only: the boiler plant node on its own thread, the runtime, one python-can virtual
bus, wall time (200x real time: a 6 s period is 30 ms), and a real stall of the runtime's cycle
thread (it sleeps through 12 deadlines while the plant runs on)."""

import threading
import time
import uuid

import can
import numpy as np

from runtime.clock import WallClock
from runtime.runtime import Runtime
from simplant.node import PlantNode

SCALE = 200.0  # loop seconds per wall second
STALL_AT, STALL_PERIODS = 20, 12  # the cycle thread sleeps before deadline 20, through 12 periods
WATCHDOG_PERIODS = 3  # the plant drives the actuators to safe after 3 silent periods
SAFE_FIRING = 0.3  # the firing rate's safe value (0.4 at the operating point)
CYCLES = 60


class StallingClock(WallClock):
    """A wall clock whose wait for one deadline first sleeps ``stall_s`` wall seconds: the
    cycle thread is away, as if the process were descheduled or paused."""

    def __init__(self, stall_at_s: float, stall_s: float, **kwargs):
        super().__init__(**kwargs)
        self._stall_at_s, self._stall_s = stall_at_s, stall_s

    def wait_until(self, t: float) -> float:
        if t == self._stall_at_s:
            time.sleep(self._stall_s)
        return super().wait_until(t)


def test_after_a_stall_the_firing_rate_moves_from_its_safe_value_at_most_du_max_a_cycle(db, baseline_coeffs):
    Ts = baseline_coeffs.Ts
    channel = f"stall-resume-{uuid.uuid4().hex}"
    epoch = time.monotonic_ns() + 100_000_000
    with can.Bus(interface="virtual", channel=channel) as plant_bus, \
            can.Bus(interface="virtual", channel=channel) as runtime_bus:
        plant = PlantNode(plant_bus, db, watchdog_s=WATCHDOG_PERIODS * Ts, safe_u={"FiringRate": SAFE_FIRING})
        stop = threading.Event()
        thread = threading.Thread(target=plant.run_wall, args=(WallClock(time_scale=SCALE, epoch_ns=epoch), Ts,
                                                               0.5 * Ts, CYCLES * Ts, stop), daemon=True)
        clock = StallingClock(STALL_AT * Ts, STALL_PERIODS * Ts / SCALE, time_scale=SCALE, epoch_ns=epoch)
        with Runtime(runtime_bus, db, {"pi": baseline_coeffs}, cycles=CYCLES) as rt:
            plant.advance_to(0.0)
            thread.start()
            try:
                rt.run(clock)
            finally:
                stop.set()
                thread.join()
            events = [e.kind for e in rt.supervisor.events]
            quantum = float(rt.io_map.output_grid[0][rt.io_map.output_index("FiringRate")])
    firing = plant.history_u[:, 1]  # the position applied at each plant exchange
    assert plant.watchdog_trips >= 1, "the stall did not trip the plant's watchdog"
    assert "stall" in events and "resume" in events, events
    at_safe = np.flatnonzero(np.abs(firing - SAFE_FIRING) < 1e-12)
    assert at_safe.size, "the firing rate never reached its safe value"
    after = firing[at_safe[-1]:]  # from the last exchange at the safe value on: the runtime's moves
    du_max = float(baseline_coeffs.du_max[1])
    moves = np.abs(np.diff(after[:8]))
    assert moves.size >= 5 and moves.max() <= du_max + quantum + 1e-12, (after[:8], du_max)
