"""`fieldloop run` as a process of its own for tests: started alone on a virtual bus in wall
time (20 Hz, no plant, no Zenoh), released at once, killed if a test leaves it running."""

import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from tests.conftest import BASELINE, REPO


@contextmanager
def running_runtime(tmp_path: Path, channel: str, *extra: str):
    """Yields the process once it is cycling (its rendezvous released)."""
    ready = tmp_path / "rendezvous"
    ready.mkdir()
    proc = subprocess.Popen([sys.executable, "-m", "fieldloop_cli.main", "run", str(BASELINE), "--zenoh", "off",
                             "--channel", channel, "--minutes", "600", "--rate", "20", "--rendezvous", str(ready),
                             *extra], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60.0
        while not (ready / "runtime.ready").exists():
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.05)
        (ready / "epoch").write_text(str(time.monotonic_ns()))
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
