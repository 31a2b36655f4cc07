"""docs/api.md's complete script, run exactly as the page shows it, from a directory of its own
(the plant file is found among the shipped examples): load a plant file, design a PI, run HIL
over a virtual CAN bus, print the IAE."""

import os
import re
import subprocess
import sys

from tests.conftest import REPO


def api_script() -> str:
    text = (REPO / "docs" / "api.md").read_text(encoding="utf-8")
    return re.search(r"```python\n(.*?)```", text, re.S).group(1)


def test_the_documented_script_runs_and_prints_what_the_page_says(tmp_path):
    script = tmp_path / "script.py"
    script.write_text(api_script())
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    run = subprocess.run([sys.executable, str(script)], cwd=tmp_path, capture_output=True, text=True, timeout=300,
                         env=env)
    assert run.returncode == 0, run.stderr
    page = (REPO / "docs" / "api.md").read_text(encoding="utf-8")
    shown = re.search(r"It prints .*?\n\n```\n(.*?)```", page, re.S).group(1)
    assert run.stdout == shown
    assert (tmp_path / "wood_berry_pi.json").exists()  # the file it wrote, where it ran

def test_the_script_is_about_fifteen_lines():
    lines = [l for l in api_script().splitlines() if l.strip() and not l.lstrip().startswith("#")]
    assert len(lines) <= 15
