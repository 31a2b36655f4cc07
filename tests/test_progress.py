"""Progress of long design work: the library's ``progress(done, total)`` callbacks (a fixed
total, ending at ``done == total`` even when the work stops early) and the command line's
click progress bar on stderr (stdout keeps only the command's own output)."""

import re

from click.testing import CliRunner

from design.lmi.api import synthesize
from design.mu.independent import design_independent, design_work
from design.mu.interaction import paired_system
from design.plant_model import load_plant_file
from design.plants import boiler_hinf
from design.progress import counting
from fieldloop_cli.main import cli
from fieldloop_cli.progress import progress
from tests.conftest import REPO

PLANTS = REPO / "examples" / "plants"
OVERLAP = ((1, 0, 0), (0, 1, 1), (0, 0, 1))


def _recorder() -> tuple[list[tuple[int, int]], object]:
    calls: list[tuple[int, int]] = []
    return calls, lambda done, total: calls.append((done, total))


def _assert_counts_up_to_one_total(calls: list[tuple[int, int]], total: int) -> None:
    assert calls, "no progress was reported"
    assert {t for _, t in calls} == {total}
    done = [d for d, _ in calls]
    assert done == sorted(done) and done[-1] == total


def test_a_disabled_bar_prints_nothing(capsys):
    with progress("LMI iterations", enabled=False) as report:
        report(3, 10)
        report(10, 10)
    assert capsys.readouterr() == ("", "")


def test_an_enabled_bar_goes_to_stderr_with_done_of_total(capsys):
    with progress("LMI iterations") as report:
        report(10, 10)
    out, err = capsys.readouterr()
    assert out == ""
    assert "LMI iterations" in err and "10/10" in err


def test_counting_completes_when_the_loop_stops_early():
    calls, record = _recorder()
    with counting(record, 50) as step:
        for k in range(1, 51):
            step(k)
            if k == 7:
                break
    assert calls[-2:] == [(7, 50), (50, 50)]


def test_the_mu_search_reports_a_fixed_total_and_ends_at_it():
    lin = load_plant_file(PLANTS / "wood_berry_no_delay.json")
    calls, record = _recorder()
    design_independent(paired_system(lin), 1.0, lin.output_names, points=20, progress=record)
    _assert_counts_up_to_one_total(calls, design_work(len(lin.output_names), 20))


def test_overlapping_lmi_counts_to_its_iteration_limit_when_it_converges_earlier():
    lin = load_plant_file(PLANTS / "example_3_1.json")
    calls, record = _recorder()
    result = synthesize(lin, "overlapping", max_iterations=50, progress=record)
    assert result.status == "converged" and result.iterations < 50
    _assert_counts_up_to_one_total(calls, 50)


def test_the_boiler_hinf_runs_share_one_total():
    calls, record = _recorder()
    boiler_hinf.synthesize(OVERLAP, max_iterations=2, progress=record)
    # The decentralized run and one run per overlapping start, 2 iterations each.
    _assert_counts_up_to_one_total(calls, 2 * (1 + boiler_hinf.OVERLAP_START_COUNT))


def test_design_mu_keeps_the_bar_off_stdout(tmp_path):
    result = CliRunner().invoke(cli, ["design", "mu", "--plant-file", str(PLANTS / "wood_berry_no_delay.json"),
                                      "--ts", "1", "--points", "20", "--report", str(tmp_path / "r.json")])
    assert result.exit_code == 0, result.output
    assert result.stdout.startswith("mu design: certified") and result.stdout.count("\n") == 1
    assert re.search(r"mu design .* (\d+)/\1 ", result.stderr)  # the bar, completed: done/total
