"""A regular install: the wheel built from this checkout (a copy of what a clone holds), installed
(not editable) into a fresh virtual environment, runs the main job from a directory that is not
the checkout.

The environment sees the interpreter's site-packages for the pinned dependencies that the
README's test line installed (building them again would test PyPI, not fieldloop); what is
tested is the wheel's own content: code, the compiled step, the DBCs and the shipped files.
"""

import shutil
import subprocess
import sys

import pytest

from tests.conftest import REPO

pytestmark = pytest.mark.slow


# What a clean clone does not have: a build left half done in the checkout (setuptools builds
# in ./build) must not decide whether the wheel builds.
_NOT_IN_A_CLONE = shutil.ignore_patterns(".git", ".venv", "build", "*.egg-info", "__pycache__", ".pytest_cache",
                                         ".hypothesis", "hil-out", "mu-out", "drill-out", "*.so")


@pytest.fixture(scope="module")
def venv(tmp_path_factory):
    root = tmp_path_factory.mktemp("install")
    source = root / "source"
    shutil.copytree(REPO, source, ignore=_NOT_IN_A_CLONE)
    wheels = root / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(wheels), str(source)],
                   check=True, timeout=900)
    env = root / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(env)], check=True, timeout=300)
    subprocess.run([str(env / "bin" / "python"), "-m", "pip", "install", "-q", "--no-deps",
                    *map(str, wheels.glob("fieldloop-*.whl"))], check=True, timeout=300)
    elsewhere = root / "elsewhere"
    elsewhere.mkdir()
    return env, elsewhere


def test_the_installed_package_is_the_wheels_not_the_checkout(venv):
    env, elsewhere = venv
    compiled = ("runtime._lti_step, runtime._mpc_step, runtime._detect, runtime._limits, runtime._receive, "
                "runtime._transmit, runtime._cycle_sample")
    where = subprocess.run([str(env / "bin" / "python"), "-c", f"import fieldloop_cli, {compiled}; "
                            "print(fieldloop_cli.__file__)"], cwd=elsewhere, capture_output=True, text=True,
                           timeout=120)
    assert where.returncode == 0, where.stderr
    assert where.stdout.strip().startswith(str(env))


def test_the_installed_command_runs_the_main_job_from_another_directory(venv):
    env, elsewhere = venv
    run = subprocess.run([str(env / "bin" / "fieldloop"), "hil", "--minutes", "2", "--zenoh", "off", "--no-plot"],
                         cwd=elsewhere, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "integrity errors 0" in run.stdout and "cycles 21" in run.stdout
    assert (elsewhere / "hil-out" / "cycles.csv").exists()


def test_the_installed_drills_run_from_the_package(venv):
    env, elsewhere = venv
    drill = subprocess.run([str(env / "bin" / "python"), "-c", "from fieldloop.shipped import shipped; "
                            "print(shipped('drills/level_sensor_fail.toml'))"], cwd=elsewhere,
                           capture_output=True, text=True, timeout=120)
    path = drill.stdout.strip()
    assert path.startswith(str(env)), drill.stderr
    run = subprocess.run([str(env / "bin" / "fieldloop"), "drill", path, "--out", str(elsewhere / "drill")],
                         cwd=elsewhere, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
