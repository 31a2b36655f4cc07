"""The loop-failure drill of the independent-design studies, in `fieldloop hil` (virtual time):
the firing-rate output freezes at minute 20, unnoticed, and the header load steps by 100 kpph
at minute 25. The independent (mu) design must keep the remaining loops stable and bounded;
what the centralized controller does is reported (docs/mu.md), not asserted."""

from pathlib import Path

from fieldloop.boiler import HilConfig, run_hil
from fieldloop.hil import BusConfig
from protocol.coefficients import load_coefficients

REPO = Path(__file__).resolve().parents[1]
DRILL = HilConfig(minutes=240.0, load_step_kpph=100.0, load_step_minute=25.0, freeze_output="FiringRate",
                  freeze_minute=20.0)


def _run(db, name):
    report, log = run_hil(load_coefficients(REPO / "examples" / f"{name}.json", db=db), db,
                          BusConfig("virtual", f"loop-failure-{name}"), DRILL)
    return {loop.name: loop for loop in report.loops}, log


def test_the_frozen_firing_rate_really_holds_and_the_load_really_steps(db):
    loops, log = _run(db, "boiler_mu")
    command = log.view("u")[:, 1]
    after = log.view("t") > 30 * 60
    assert loops["header_pressure"].final_error > 0.01  # pressure is lost with its loop
    assert command[after].std() > 0  # the controller, unaware, still moves its command


def test_the_independent_design_keeps_the_remaining_loops_stable_and_bounded(db):
    loops, _ = _run(db, "boiler_mu")
    assert abs(loops["drum_level"].final_error) < 0.005 and loops["drum_level"].max_abs_error < 0.1
    assert abs(loops["steam_temperature"].final_error) < 0.5 and loops["steam_temperature"].max_abs_error < 5.0


def test_the_centralized_outcome_is_reported(db, capsys):
    loops, _ = _run(db, "boiler_centralized")
    with capsys.disabled():
        print("\ncentralized controller, firing frozen + 100 kpph: "
              + ", ".join(f"{n} max |e| {l.max_abs_error:.4g} final e {l.final_error:.4g}" for n, l in loops.items()))
    assert set(loops) == {"drum_level", "header_pressure", "steam_temperature"}
