"""bench/startup.py in quick mode: it times every case in fresh interpreters and prints its
table and targets (shape, never speed)."""

import re
import subprocess
import sys

import pytest

from bench import startup
from tests.conftest import free_port


def test_the_quick_startup_bench_prints_each_case_against_the_baseline_and_both_targets(capsys):
    assert startup.main(["--quick", "--runs", "1"]) == 0
    text = capsys.readouterr().out
    assert "command: python -m bench.startup --quick --runs 1" in text and "noisy single-machine" in text
    rows = re.findall(r"^\| (baseline: .*|fieldloop .*) \| ([\d.]+) \| ([\d.]+) \|$", text, re.M)
    assert [r[0] for r in rows] == [label for label, _ in startup.CASES]
    assert float(rows[0][2]) == 1.0 and all(float(r[1]) > 0 for r in rows)
    assert len(re.findall(r"^target: .*: (met|not met)", text, re.M)) == 2


def _imported_by(args: list[str], modules: tuple[str, ...]) -> list[str]:
    """Which of ``modules`` a child process holds after running ``fieldloop ARGS`` (which must succeed)."""
    code = ("import sys\nfrom fieldloop_cli.main import cli\ntry:\n    cli(%r)\nexcept SystemExit as exit:\n"
            "    assert not exit.code, exit.code\nprint(','.join(m for m in %r if m in sys.modules))" % (args, modules))
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return result.stdout.splitlines()[-1].split(",")


@pytest.mark.parametrize("label, args", [
    ("fieldloop --help", ["--help"]),
    ("fieldloop hil --no-plot", ["hil", "--no-plot", "--minutes", "0.1", "--zenoh", "tcp/127.0.0.1:{port}"]),
])
def test_each_case_times_only_modules_its_command_imports(label, args, tmp_path):
    modules = dict(startup.CASES)[label]
    args = [a.format(port=free_port()) for a in args] + (["--out", str(tmp_path)] if args[0] == "hil" else [])
    assert _imported_by(args, modules) == list(modules)
