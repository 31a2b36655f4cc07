"""The fleet on Zenoh: boilers as plant and runtime processes around a router, lock-stepped, each
boiler with one boiler's figures; a killed runtime takes only its own boilers to their safe
values. Real child processes on 127.0.0.1; wall-clock figures are never asserted."""

import pytest

from fieldloop.fleet import TOLERANCE, format_fleet_table, run_fleet

KILLED = 1


@pytest.fixture(scope="module")
def killed_fleet(tmp_path_factory):
    # 4 boilers, 2 runtimes, 12 plant minutes (through the load step at minute 10), paced at
    # 60 exchanges per wall second so the run lasts about 2 s and the kill lands inside it.
    return run_fleet(4, 2, minutes=12.0, out_dir=tmp_path_factory.mktemp("fleet"), rate_hz=60.0,
                     kill_runtime=KILLED, kill_after_s=0.7, timeout_s=120.0)


def test_the_boilers_of_the_live_runtime_have_one_boilers_figures(killed_fleet):
    untouched = killed_fleet.untouched
    assert [r.boiler for r in untouched] == [0, 1] and all(r.runtime_cycles == 121 for r in untouched)
    assert killed_fleet.max_relative_deviation() <= TOLERANCE
    assert all(r.watchdog_trips == 0 and r.unanswered == 0 and r.integrity_errors == 0 for r in untouched)


def test_a_killed_runtimes_boilers_go_to_their_safe_values(killed_fleet):
    orphans = killed_fleet.orphaned
    assert [r.boiler for r in orphans] == [2, 3] and all(r.runtime_cycles is None for r in orphans)
    for result in orphans:
        assert result.watchdog_trips == 1 and result.unanswered > 0
        assert dict(result.final_u)["FiringRate"] == pytest.approx(0.3)  # the bench's safe value


def test_the_fleet_leaves_no_process_or_port_behind(killed_fleet):
    assert killed_fleet.leftover_children == () and killed_fleet.leftover_ports == ()


def test_the_table_compares_every_loop_with_one_boiler_and_names_the_kill(killed_fleet):
    table = format_fleet_table(killed_fleet)
    for loop in ("drum_level", "header_pressure", "steam_temperature"):
        assert loop in table
    assert "2 of 2" in table and f"runtime {KILLED} killed: 2 of its 2 boilers' watchdogs tripped" in table


@pytest.mark.slow
def test_a_hundred_boilers_on_four_runtimes_have_one_boilers_figures(tmp_path):
    # 300 loops; 3 plant minutes (31 cycles each) with the load step at minute 1 keep it to
    # seconds, most of them the processes' start: the hour-long run's figures are in docs/scale.md.
    report = run_fleet(100, 4, minutes=3.0, load_step=(1.0, 30.0), out_dir=tmp_path, timeout_s=600.0)
    assert len(report.results) == 100 and {r.runtime for r in report.results} == {0, 1, 2, 3}
    assert {r.plant_process for r in report.results} == {0, 1, 2, 3}
    assert report.max_relative_deviation() <= TOLERANCE
    assert all(r.runtime_cycles == 31 and r.integrity_errors == 0 for r in report.results)
    assert report.leftover_children == () and report.leftover_ports == ()


@pytest.mark.slow  # processes and a router: about 10 s
def test_the_cli_runs_the_fleet_and_exits_zero_when_every_live_boiler_matches(tmp_path):
    from click.testing import CliRunner

    from fieldloop_cli.main import cli

    result = CliRunner().invoke(cli, ["hil", "--scenario", "fleet", "--boilers", "3", "--runtimes", "2",
                                      "--minutes", "2", "--load-step-at", "1", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "3 boilers (9 loops), 2 runtime processes" in result.output
    assert "boilers with one boiler's figures (relative 1e-09, IAE, max |e|, final e): 3 of 3" in result.output
