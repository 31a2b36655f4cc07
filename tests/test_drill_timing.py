"""The timing drill and its helpers: behaviour only, never how fast (CI machines are noisy)."""

from __future__ import annotations

import builtins
import csv
import gc
import io
import json
import os
import shutil
import threading
import time

import can
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given
from hypothesis import strategies as st

from fieldloop.plant_timing import ExchangeTimes, TimedPlantNode, serve, twin_of
from fieldloop.cycle_probe import ThreadProbe
from fieldloop.plant_timing import PERCENTILE_KEYS
from fieldloop.timing_cycles import MAX_LISTED, Window, overrun_rows, policy_actions
from fieldloop.timing_drill import (
    QUICK_CYCLES, REPORT_FORMAT, REPORT_KEYS, WARM_UP_CYCLES, DrillConfig, plant_settings,
)
from fieldloop.timing_plant import PlantProcess, PlantSetup
from fieldloop_cli.drill import drill
from protocol.errors import ConfigurationError
from runtime import realtime as rt
from runtime.clock import WallClock
from runtime.executor import Executor
from runtime.record import CycleLog
from runtime.supervisor import Supervisor
from simplant.node import Scenario

# One xdist worker runs this whole module (README line 2: --dist loadgroup): two real-time
# drills at once, each pinning a SCHED_FIFO loop, can starve each other's SCHED_OTHER plant child
pytestmark = pytest.mark.xdist_group("realtime")

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CAUSES = ("late wake-up", "host stall", "switched out", "mode change", "after a skip", "long cycle")
SETTINGS = ("pm_qos", "scheduler", "affinity", "timer_slack", "gc")


def _drill(tmp_path, *args):
    result = CliRunner().invoke(drill, ["timing", "--quick", "--rate", "500", "--out", str(tmp_path), "--json", *args])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout.strip().splitlines()[-1])


def _check_report(report, tmp_path):
    assert set(REPORT_KEYS) <= set(report)
    assert report["format"] == REPORT_FORMAT
    assert report["cycles_planned"] == QUICK_CYCLES
    assert 0 < report["cycles"] <= QUICK_CYCLES
    assert set(report["lateness_us"]) == set(PERCENTILE_KEYS)
    L = report["lateness_us"]
    assert 0 <= L["min"] <= L["p50"] <= L["p99"] <= L["p99_9"] <= L["max"]
    for key in ("compute_us", "io_us", "cycle_us"):
        assert set(report[key]) == {"p50", "p99", "max"}
        assert 0 < report[key]["p50"] <= report[key]["max"]
    op = report["overrun_policy"]
    assert {"policy", "overruns", "ran_late", "skipped_after", "skipped_deadlines"} <= set(op)
    assert op["ran_late"] + op["skipped_after"] <= op["overruns"]
    for name in SETTINGS:
        assert {"requested", "granted", "value", "detail"} <= set(report["realtime"][name])
    assert isinstance(report["realtime"]["refusals"], list)
    assert report["runtime"]["frames_tx"] > 0 and report["runtime"]["frames_rx"] > 0
    assert report["plant"]["frames_tx"] > 0 and report["plant"]["frames_rx"] > 0  # frames flowed both ways
    assert report["plant"]["exchanges"] > 0 and report["plant"]["alive_after"] is False
    assert report["runtime"]["plant_errors"] == []
    assert len(report["runtime"]["gc_collections"]) == 3
    assert {"busy_pct", "own_pct", "load_pct", "other_pct", "steal_pct"} <= set(report["machine"])
    assert {"cpu_model", "cpus", "kernel", "python"} <= set(report["machine"])
    # The written report is the printed one; the PNG and the CSV exist.
    assert json.loads((tmp_path / "drill.json").read_text()) == report
    assert (tmp_path / "lateness.png").read_bytes()[:8] == PNG_MAGIC
    # The CSV holds the warm-up's rows too (k below warm_up.cycles), before the measured ones.
    assert (tmp_path / "cycles.csv").read_text().count("\n") == report["warm_up"]["executed"] + report["cycles"] + 1


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _watch_cycle_thread_io(monkeypatch) -> tuple[list, list]:
    """Record every file opened and directory read by the cycle thread while it runs a cycle,
    and each cycle watched (so a run that never went through the watch shows as such)."""
    cycle_thread, touched, watched_cycles = [], [], []
    real_cycle = Executor._cycle

    def cycle(self, *args):
        watched_cycles.append(1)
        cycle_thread[:] = [threading.get_ident()]
        try:
            return real_cycle(self, *args)
        finally:
            cycle_thread.clear()

    def watched(module, name):
        real = getattr(module, name)

        def call(*args, **kwargs):
            if cycle_thread == [threading.get_ident()]:
                touched.append((name, args[:1]))
            return real(*args, **kwargs)
        monkeypatch.setattr(module, name, call)

    monkeypatch.setattr(Executor, "_cycle", cycle)
    for module, name in ((builtins, "open"), (io, "open"), (os, "open"), (os, "scandir"), (os, "listdir"),
                         (os, "stat"), (os, "lstat")):
        watched(module, name)
    return touched, watched_cycles


@pytest.fixture(scope="module")
def default_drill(tmp_path_factory):
    """One quick drill with no options (the plant in its own process), read by several tests;
    the third item: the files and directories its cycle thread touched in its cycles, and the
    cycles watched."""
    out = tmp_path_factory.mktemp("drill")
    with pytest.MonkeyPatch.context() as monkeypatch:
        touched = _watch_cycle_thread_io(monkeypatch)
        report = _drill(out)
    return report, out, touched


def test_quick_drill_reports_the_documented_keys_and_writes_the_histogram(default_drill):
    report, tmp_path, _ = default_drill
    _check_report(report, tmp_path)
    assert report["rate_hz"] == 500 and report["spin_us"] == 0 and report["gc_in_loop"] is False
    assert report["realtime"]["gc"]["granted"] is True  # the runtime's default in wall time
    for name in ("pm_qos", "scheduler", "affinity", "timer_slack"):
        assert report["realtime"][name]["requested"] is None
    assert report["load"]["enabled"] is False


def test_privileged_settings_are_granted_or_reported_never_fatal(tmp_path):
    cpu = sorted(os.sched_getaffinity(0))[0]
    report = _drill(tmp_path, "--spin", "0.0002", "--fifo", "80", "--pm-qos", "--affinity", str(cpu),
                    "--timer-slack", "1", "--load", "--overrun", "late")
    _check_report(report, tmp_path)
    for name in ("pm_qos", "scheduler", "affinity", "timer_slack"):
        o = report["realtime"][name]
        assert o["requested"] is not None
        assert o["granted"] or any(line.startswith(name) for line in report["realtime"]["refusals"])
    assert report["overrun_policy"]["policy"] == "late"
    assert report["load"]["enabled"] is True and report["load"]["cpu"] is not None
    # The settings do not outlive the drill (it ran in this process).
    assert rt.current_scheduler()[0] != "SCHED_FIFO"
    assert gc.isenabled()


def test_the_plant_runs_in_its_own_process_on_the_unix_bus_and_is_gone_afterwards(default_drill):
    plant = default_drill[0]["plant"]
    assert plant["where"] == "process" and plant["interface"] == "unix"
    assert plant["pid"] != plant["runtime_pid"] == os.getpid()
    assert plant["exit_code"] == 0 and _gone(plant["pid"])
    assert plant["bus"]["runtime_side"]["frames_rx"] > 0 and plant["bus"]["plant_side"]["frames_rx"] > 0
    assert not os.path.exists(plant["channel"])  # the bus directory is removed with the child


def test_the_measured_cycles_start_after_a_reported_warm_up(default_drill):
    report, tmp_path, _ = default_drill
    warm = report["warm_up"]
    assert warm["cycles"] == WARM_UP_CYCLES and 1 <= warm["executed"] <= WARM_UP_CYCLES
    assert warm["executed"] + warm["skipped_deadlines"] == WARM_UP_CYCLES
    assert set(warm["first_cycle_us"]) == {"lateness", "compute", "io"}
    with open(tmp_path / "cycles.csv", encoding="utf-8") as fh:
        ks = [int(row["k"]) for row in csv.DictReader(fh)]
    assert ks[0] == 0 and ks[warm["executed"]] >= WARM_UP_CYCLES > ks[warm["executed"] - 1]
    assert report["cycles"] + report["overrun_policy"]["skipped_deadlines"] == report["cycles_planned"]


def test_every_measured_overrun_is_listed_with_a_cause(tmp_path, monkeypatch):
    # Every 25th cycle's update busy-waits 3 ms, longer than the 2 ms period at 500 Hz: those
    # cycles overrun on any machine, so the listing has rows to check even on a quiet one.
    real_update, forced = Supervisor.update, []

    def long_update(self, k, *args):
        if k % 25 == 24:
            forced.append(int(k))
            end = time.perf_counter() + 3e-3
            while time.perf_counter() < end:
                pass
        return real_update(self, k, *args)

    monkeypatch.setattr(Supervisor, "update", long_update)
    report = _drill(tmp_path)
    listed, counted = report["overruns"], report["overrun_policy"]["overruns"]
    measured_forced = [k for k in forced if k >= WARM_UP_CYCLES]
    assert len(measured_forced) >= 5 and counted >= len(measured_forced)
    assert len(listed) == min(counted, MAX_LISTED)
    if counted > MAX_LISTED:  # a machine that overran often besides: the listing holds the first ones
        measured_forced = [k for k in measured_forced if k <= listed[-1]["k"]]
    assert set(measured_forced) <= {row["k"] for row in listed}
    for row in listed:
        assert row["k"] >= WARM_UP_CYCLES
        assert row["cause"] in CAUSES
        assert row["finished_us"] == pytest.approx(row["lateness_us"] + row["compute_us"] + row["io_us"], abs=0.2)
        assert row["cpu_us"] >= 0 and row["faults"] >= 0 and row["switches"] >= 0  # the drill's probe
    assert all(row["compute_us"] >= 3000 for row in listed if row["k"] in measured_forced)  # the update's wait


def test_an_overrun_is_told_apart_by_where_its_time_went():
    period = 1e-3
    log, probe = CycleLog(9, ["y"], ["u"]), ThreadProbe(9)
    # k 0 is the warm-up; then a late wake-up, a host stall, a mode change, a cycle after a skip, one
    # switched out, a long one.
    for k, late, mode, overrun, cpu_us, wall_us, switches in [
            (0, 0.0, 2, True, 900, 900, 0), (1, 0.7e-3, 2, True, 300, 300, 0), (2, 0.0, 2, True, 100, 900, 0),
            (3, 0.0, 3, True, 800, 800, 0), (5, 0.0, 3, True, 900, 900, 0), (6, 0.0, 3, True, 100, 900, 1),
            (7, 0.0, 3, True, 900, 900, 0), (8, 0.0, 3, False, 200, 200, 0)]:
        r = log.slot()
        log.k[r], log.lateness[r], log.mode[r], log.overrun[r], log.compute[r] = k, late, mode, overrun, wall_us * 1e-6
        log.rows += 1
        n = probe.rows
        probe.cpu_ns[n], probe.wall_ns[n], probe.switches[n] = cpu_us * 1000, wall_us * 1000, switches
        probe.rows += 1
    rows = overrun_rows(Window(log, 1), [], period, probe)
    assert [(row["k"], row["cause"]) for row in rows] == [
        (1, "late wake-up"), (2, "host stall"), (3, "mode change"), (5, "after a skip"), (6, "switched out"),
        (7, "long cycle")]
    assert rows[1]["away_us"] == 800.0 and rows[1]["switches"] == 0 and rows[4]["switches"] == 1
    assert policy_actions(Window(log, 1), "skip", 8)["skipped_deadlines"] == 1  # deadline 4


def test_the_garbage_collector_is_frozen_and_paused_in_the_drills_loop(default_drill):
    report = default_drill[0]
    assert report["realtime"]["gc"]["granted"] is True and report["gc_in_loop"] is False
    # The run's only full collection is the one before the loop (the executor's): in it, the
    # young generations are collected only in a cycle's spare time, the oldest never.
    assert report["runtime"]["gc_collections"][2] == 1


def test_the_plant_process_follows_the_runtimes_real_time_settings_one_notch_down():
    cpus = sorted(os.sched_getaffinity(0))
    settings = rt.RealtimeSettings(fifo_priority=80, affinity=(cpus[0],))
    others = tuple(cpus[1:]) or None
    assert plant_settings(DrillConfig(realtime=settings)) == (79, others)
    assert plant_settings(DrillConfig(realtime=rt.RealtimeSettings(fifo_priority=1))) == (None, None)  # none below
    assert plant_settings(DrillConfig(realtime=settings, plant_follows_realtime=False)) == (None, None)
    assert plant_settings(DrillConfig()) == (None, None)  # a plain runtime: a plain plant
    assert plant_settings(DrillConfig(realtime=rt.RealtimeSettings(affinity=tuple(cpus)))) == (None, None)


def test_the_cycle_thread_opens_no_file_and_reads_no_directory(default_drill):
    report, _, (touched, watched_cycles) = default_drill
    assert report["cycles"] > 0
    assert len(watched_cycles) >= report["cycles"]  # every cycle ran under the watch
    assert touched == []


def test_the_in_thread_plant_stays_available_for_comparison(tmp_path):
    report = _drill(tmp_path, "--plant-thread")
    _check_report(report, tmp_path)
    assert report["plant"]["where"] == "thread" and report["plant"]["pid"] == os.getpid()
    assert report["plant"]["interface"] == "virtual"


def test_a_plant_child_that_never_gets_its_epoch_leaves_at_once(tmp_path):
    child = PlantProcess(PlantSetup(str(tmp_path / "bus"), 6.0, 100.0, 60.0), tmp_path / "plant.stderr")
    child.start()
    report = child.finish(timeout_s=30.0)
    assert report["alive_after"] is False and _gone(report["pid"])
    assert report["exchanges"] == 0 and report["errors"] == []


@pytest.mark.parametrize("line, field", [
    (b'{"channel": "d"}\n', "setup"),
    (b"not json\n", "setup"),
    (b'{"channel": "d", "Ts": 6' + b" " * 70000 + b"}\n", "setup"),
    (b'{"channel": "", "Ts": 6, "rate_hz": 1, "horizon_s": 6, "step_s": 0.5, "load_steps": [], "fifo_priority": null, '
     b'"affinity": null}\n', "setup.channel"),
    (b'{"channel": "d", "Ts": -6, "rate_hz": 1, "horizon_s": 6, "step_s": 0.5, "load_steps": [], '
     b'"fifo_priority": null, "affinity": null}\n', "setup.Ts"),
    (b'{"channel": "d", "Ts": 6, "rate_hz": 1, "horizon_s": 6, "step_s": 0.5, "load_steps": [[1]], '
     b'"fifo_priority": null, "affinity": null}\n', "setup.load_steps"),
])
def test_the_plant_childs_setup_line_is_bounded_and_refused_by_field(line, field):
    with pytest.raises(ConfigurationError) as err:
        PlantSetup.from_line(line)
    assert err.value.field == field


@given(priority=st.none() | st.integers(1, 99), cpus=st.none() | st.lists(st.integers(0, 4095), min_size=1,
                                                                            max_size=8).map(tuple),
       steps=st.lists(st.tuples(st.floats(0, 1e6), st.floats(-1e3, 1e3)), max_size=4).map(tuple))
def test_the_plant_childs_setup_line_round_trips(priority, cpus, steps):
    setup = PlantSetup("/tmp/d", 6.0, 1000.0, 600.0, 0.5, steps, priority, cpus)
    assert PlantSetup.from_line(setup.to_line()) == setup


@pytest.mark.parametrize("name, value", [
    ("fifo_priority", 0), ("fifo_priority", 100), ("fifo_priority", True), ("fifo_priority", 7.5),
    ("affinity", []), ("affinity", [-1]), ("affinity", [4096]), ("affinity", [True]), ("affinity", "0"),
])
def test_the_plant_childs_scheduling_is_refused_by_field_when_out_of_range(name, value):
    data = json.loads(PlantSetup("/tmp/d", 6.0, 100.0, 60.0).to_line())
    data[name] = value
    with pytest.raises(ConfigurationError) as err:
        PlantSetup.from_line(json.dumps(data).encode() + b"\n")
    assert err.value.field == f"setup.{name}"


def test_the_plants_first_exchange_is_half_a_period_before_the_first_deadline_like_every_other(db):
    bus = can.Bus(interface="virtual", channel=f"first-exchange-{os.getpid()}")
    try:
        node, twin = TimedPlantNode(bus, db), twin_of(db, Scenario(), 0.5)
        clock = WallClock(time_scale=600.0, epoch_ns=time.monotonic_ns() + 500_000_000)  # Ts = 6 s: 10 ms
        times = serve(node, clock, 6.0, 3.0, 12.0, threading.Event(), twin)
    finally:
        bus.shutdown()
    assert node.history_t.tolist() == [-3.0, 3.0, 9.0]  # loop time k * Ts - offset, from k = 0
    assert times.n == 3 and bool(np.all(times.busy_ns[:3] > 0))
    assert len(twin.history_t) > 0  # the twin ran first, on a bus of its own that drops everything


def test_exchange_timing_counts_the_exchanges_whose_frames_came_after_their_deadline():
    times = ExchangeTimes(4)
    for k, (late_us, busy_us) in enumerate([(10, 100), (400, 200), (150, 400), (0, 499)]):
        times.record(k * 6.0 - 3.0, late_us * 1000, busy_us * 1000)
    times.record(99.0, 0, 0)  # beyond the capacity: not kept
    summary = times.summary(6.0, 3.0, 500e-6)  # half a 1 ms period
    assert summary["exchanges"] == 4 and summary["after_deadline"] == 2
    assert summary["worst"] == [[1, 400.0, 200.0], [2, 150.0, 400.0]]
    assert summary["duration_us"]["max"] == 499.0 and summary["lateness_us"]["max"] == 400.0


def test_a_missing_bench_file_is_refused_by_name():
    result = CliRunner().invoke(drill, ["timing", "--bench", "no-such-bench.toml"])
    assert result.exit_code != 0 and "no-such-bench.toml" in result.output


# --- runtime.realtime: every helper restores what it changed ----------------------------------


def test_sched_fifo_restores_the_policy_or_reports_the_refusal():
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    with rt.sched_fifo(10) as outcome:
        if outcome.granted:
            assert rt.current_scheduler() == ("SCHED_FIFO", 10)
        else:
            assert outcome.refused and "refused" in outcome.detail
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    assert rt.current_scheduler()[0] == "SCHED_OTHER"


def test_sched_fifo_restores_after_an_exception_in_the_loop():
    with pytest.raises(ZeroDivisionError):
        with rt.sched_fifo(10):
            1 / 0
    assert rt.current_scheduler()[0] == "SCHED_OTHER"


def test_a_permission_error_is_reported_not_raised(monkeypatch):
    def refuse(*_):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(rt.os, "sched_setscheduler", refuse)
    with rt.sched_fifo(80) as outcome:
        assert outcome.refused and "Operation not permitted" in outcome.detail
        assert outcome.value == "SCHED_OTHER 0"


def test_out_of_range_priority_is_refused():
    with rt.sched_fifo(1000) as outcome:
        assert outcome.refused and "outside" in outcome.detail


def test_affinity_is_restored():
    before = os.sched_getaffinity(0)
    cpu = sorted(before)[-1]
    with rt.cpu_affinity([cpu]) as outcome:
        assert outcome.granted and os.sched_getaffinity(0) == {cpu}
    assert os.sched_getaffinity(0) == before


def test_timer_slack_is_restored():
    before = rt.read_timer_slack_ns()
    if before is None:
        pytest.skip("no prctl on this platform")
    with rt.timer_slack(1234) as outcome:
        assert outcome.granted and rt.read_timer_slack_ns() == 1234
    assert rt.read_timer_slack_ns() == before


def test_gc_is_collected_disabled_and_re_enabled():
    assert gc.isenabled()
    with rt.gc_paused() as outcome:
        assert outcome.granted and not gc.isenabled()
        assert "collected" in outcome.detail
    assert gc.isenabled()


def test_gc_freezes_what_lives_at_the_start_and_thaws_it_at_the_end():
    assert gc.get_freeze_count() == 0
    with rt.gc_paused(freeze=True) as outcome:
        assert gc.get_freeze_count() > 0 and "froze" in outcome.detail
    assert gc.get_freeze_count() == 0 and gc.isenabled()


def test_collect_young_collects_only_what_is_due():
    with rt.gc_paused():
        gc.collect()
        assert rt.collect_young() == -1  # nothing allocated: nothing due
        threshold = gc.get_threshold()[0]
        garbage = [[] for _ in range(threshold + 1)]
        assert rt.collect_young() in (0, 1)
        assert gc.get_count()[0] < threshold  # the young generation was collected
        del garbage


def test_pm_qos_request_is_withdrawn_on_exit():
    before = rt.read_pm_qos_us()
    with rt.pm_qos(0) as outcome:
        if outcome.granted:
            assert rt.read_pm_qos_us() == 0
        else:
            assert outcome.refused and outcome.detail
    assert rt.read_pm_qos_us() == before


def test_pm_qos_without_the_device_is_reported(tmp_path):
    with rt.pm_qos(0, path=str(tmp_path / "no-such-device")) as outcome:
        assert outcome.refused and "cannot open" in outcome.detail


def test_realtime_applies_and_restores_everything():
    before = (rt.current_scheduler(), os.sched_getaffinity(0), rt.read_timer_slack_ns(), gc.isenabled(),
              rt.read_pm_qos_us())
    cpu = sorted(os.sched_getaffinity(0))[0]
    settings = rt.RealtimeSettings(pm_qos_us=0, fifo_priority=5, affinity=(cpu,), timer_slack_ns=1000,
                                   gc_disable=True)
    with rt.realtime(settings) as report:
        assert [o.name for o in report.outcomes] == list(SETTINGS)
        assert all(o.requested is not None for o in report.outcomes)
        assert all(o.granted or o.detail for o in report.outcomes)
        assert set(report.as_dict()) == set(SETTINGS)
        assert not gc.isenabled()
    after = (rt.current_scheduler(), os.sched_getaffinity(0), rt.read_timer_slack_ns(), gc.isenabled(),
             rt.read_pm_qos_us())
    assert after == before


def test_nothing_requested_changes_nothing():
    with rt.realtime(rt.RealtimeSettings()) as report:
        assert all(o.requested is None and not o.refused for o in report.outcomes)
        assert report.refusals == []
        assert gc.isenabled()


# --- the benchmark, quick mode: it runs, not how fast -------------------------------------------


@pytest.mark.skipif(not (shutil.which("cyclictest") or shutil.which("gcc")), reason="no cyclictest and no gcc")
@pytest.mark.slow
def test_timer_floor_quick_runs_with_the_c_loop_when_asked():
    from bench.timer_floor import main

    if not shutil.which("gcc"):
        pytest.skip("no gcc for the C loop")
    out = io.StringIO()
    result = main(["--quick", "--cycles", "50", "--rate", "200", "--floor", "c", "--rows", "plain,+ final spin"],
                  out=out)
    names = [r["name"] for r in result["rows"]]
    assert "floor, plain" in names and "plain" in names and "+ final spin" in names
    for r in result["rows"]:
        assert r["cycles"] > 0 and r["p50_us"] <= r["p99_us"] <= r["max_us"]
        assert r["tool"] in ("c", "drill")
    text = out.getvalue()
    assert "| plain | drill |" in text and "noisy" in text and "machine:" in text


@pytest.mark.slow
def test_the_timing_drill_runs_on_a_process_bench_and_its_report_parses(tmp_path):
    bench = os.path.join(os.path.dirname(__file__), "..", "examples", "benches", "one_host.toml")
    result = CliRunner().invoke(drill, ["timing", "--bench", bench, "--rate", "50", "--quick",
                                        "--json", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output.strip().splitlines()[-1])
    assert report["cycles"] + report["skipped_deadlines"] == QUICK_CYCLES  # wall time: a stall skips deadlines
    assert report["cleanup"] == {"alive_children": [], "bound_ports": []}
    assert set(report["lateness_us"]) == {"p50", "p99", "p99_9", "max"}
