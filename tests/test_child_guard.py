"""Bench children die with the bench: a python-can-remote server started through the guard by a
process that is then killed with SIGKILL ends and frees its port (Linux)."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from fieldloop.nodes import wait_for_port
from fieldloop.process_bench import port_is_free
from tests.conftest import free_port

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")

PARENT = textwrap.dedent("""
    import subprocess, sys, time
    from fieldloop.child_guard import guarded
    port = sys.argv[1]
    child = subprocess.Popen(guarded([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "guard-test",
                                      "-H", "127.0.0.1", "-p", port]), start_new_session=True,
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    print(child.pid, flush=True)
    time.sleep(600)
""")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as fh:  # a zombie is dead, only not yet reaped
        return fh.read().split(")")[-1].split()[0] != "Z"


def test_a_guarded_can_server_ends_when_its_parent_is_killed(tmp_path):
    port = free_port()
    parent = subprocess.Popen([sys.executable, "-c", PARENT, str(port)], stdout=subprocess.PIPE, text=True)
    child = int(parent.stdout.readline())
    try:
        assert wait_for_port("127.0.0.1", port, 20.0), "the server did not start"
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 10.0
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(child), "the CAN server outlived its killed parent"
        while not port_is_free(port) and time.monotonic() < deadline:  # the kernel closes it as the process goes
            time.sleep(0.05)
        assert port_is_free(port)
    finally:
        if _alive(child):
            os.kill(child, signal.SIGKILL)


def test_the_guard_refuses_to_start_a_child_whose_parent_is_already_gone():
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    result = subprocess.run([sys.executable, "-m", "fieldloop.child_guard", str(gone.pid), "--", "true"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode != 0 and "is gone" in result.stderr
