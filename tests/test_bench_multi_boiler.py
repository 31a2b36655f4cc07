"""bench/multi_boiler_speed.py in quick mode: it runs both fuel-economy cases and prints the
speed, the profile split, the split of the run itself and the kernels' costs (behaviour,
never speed)."""

import io

import pytest

from bench import multi_boiler_speed


@pytest.fixture(scope="module")
def quick():
    out = io.StringIO()
    result = multi_boiler_speed.main(["--quick", "--top", "4"], out=out)
    return out.getvalue(), result


def test_quick_mode_prints_the_header_and_the_speed_of_both_cases(quick):
    text, result = quick
    assert "command: python -m bench.multi_boiler_speed --quick --top 4" in text
    assert "machine: " in text and "date: " in text and "noisy single-machine measurements" in text
    assert "| case | runs | cycles | plant s | wall s best | wall s median | x real time best |" in text
    assert [r["case"] for r in result["speed"]] == ["baseline (PI, 13 loops)", "PI without CO loops + Laguerre MPC"]
    for r in result["speed"]:
        assert r["plant_s"] == pytest.approx(60.0 * result["minutes"])
        assert r["cycles"] == 151 and r["x_best"] >= r["x_median"] > 0


def test_the_profile_split_names_the_dominant_part_and_adds_up(quick):
    text, result = quick
    for label, profile in result["profiles"].items():
        shares = [p["share"] for p in profile["parts"]]
        assert sum(shares) == pytest.approx(1.0, abs=1e-6), label
        assert shares == sorted(shares, reverse=True)
        assert f"dominant: {profile['parts'][0]['part']}" in text
        assert any(p["part"] == "plant model + RK4" for p in profile["parts"])
    mpc_parts = {p["part"] for p in result["profiles"]["PI without CO loops + Laguerre MPC"]["parts"]}
    assert "MPC kernel (estimator, QP vectors, limits)" in mpc_parts
    assert "QP solver (DAQP and its wrapper)" in mpc_parts


def test_the_run_is_split_where_it_happened_and_adds_up(quick):
    text, result = quick
    for label, split in result["split"].items():
        labels = [p["part"] for p in split]
        assert labels[0].startswith("plant node advance_to") and labels[-1].startswith("rest")
        assert sum(p["share"] for p in split) == pytest.approx(1.0)
        assert all(p["seconds"] > 0 for p in split[:-1])
        assert f"split of the best 15-min run itself, {label}" in text


def test_every_kernel_is_timed_alone(quick):
    _, result = quick
    kernels = result["kernels"]["PI without CO loops + Laguerre MPC"]
    assert [k["kernel"].split(":")[0] for k in kernels] == ["pi", "mpc"]
    # The MPC's inputs: its two controlled variables and the four banded CO measurements.
    assert kernels[1]["kernel"].startswith("mpc: laguerre_mpc (6 in, 2 out)")
    assert all(k["us_per_cycle"] > 0 for k in kernels)


def test_bad_options_are_refused():
    with pytest.raises(SystemExit):
        multi_boiler_speed.parse_args(["--repeat", "0"])
