"""``fieldloop design multi-boiler-pi`` and ``multi-boiler-mpc``: the files the fuel-economy
scenario runs, written by the command line."""

import json

from click.testing import CliRunner

from fieldloop_cli.main import cli
from protocol.coefficients import load_coefficients
from simplant.multi_boiler_node import load_multi_boiler_database


def test_the_pi_set_without_co_loops_and_the_mpc_designed_against_it(tmp_path):
    pi, mpc = tmp_path / "pi_ub.json", tmp_path / "mpc.json"
    runner = CliRunner()
    result = runner.invoke(cli, ["design", "multi-boiler-pi", "--no-co-loops", "-o", str(pi)])
    assert result.exit_code == 0, result.output
    db = load_multi_boiler_database()
    pi_set = load_coefficients(pi, db=db)
    assert result.output == f"wrote {pi} (sha256 {pi_set.sha256})\n"
    assert not any(b.signal.startswith("COFiring.") for b in pi_set.outputs)

    result = runner.invoke(cli, ["design", "multi-boiler-mpc", "--pi", str(pi), "-o", str(mpc)])
    assert result.exit_code == 0, result.output
    mpc_set = load_coefficients(mpc, db=db)
    assert result.output == f"wrote {mpc} (sha256 {mpc_set.sha256})\n"
    assert mpc_set.metadata["design"]["pi_set"]["sha256"] == pi_set.sha256


def test_the_pi_baseline_keeps_the_co_loops_by_default(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "examples").mkdir()
    result = CliRunner().invoke(cli, ["design", "multi-boiler-pi"])
    assert result.exit_code == 0, result.output
    assert result.output.startswith("wrote examples/multi_boiler_pi.json (sha256 ")
    outputs = json.loads((tmp_path / "examples" / "multi_boiler_pi.json").read_text(encoding="utf-8"))["bindings"]["outputs"]
    assert any(b["signal"].startswith("COFiring.") for b in outputs)


def test_the_mpc_names_a_missing_pi_file(tmp_path):
    result = CliRunner().invoke(cli, ["design", "multi-boiler-mpc", "--pi", str(tmp_path / "none.json"),
                                      "-o", str(tmp_path / "mpc.json")])
    assert result.exit_code != 0 and "none.json" in result.output
    assert not (tmp_path / "mpc.json").exists()


def test_the_offgas_master_set_goes_to_its_own_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "examples").mkdir()
    result = CliRunner().invoke(cli, ["design", "multi-boiler-pi", "--co-loops", "offgas"])
    assert result.exit_code == 0, result.output
    assert result.output.startswith("wrote examples/multi_boiler_pi_offgas.json (sha256 ")
    document = json.loads((tmp_path / "examples" / "multi_boiler_pi_offgas.json").read_text(encoding="utf-8"))
    assert "OffGasSensors.Surplus" in [b["signal"] for b in document["bindings"]["inputs"]]
