"""A restarted `fieldloop run` takes over exactly what it was running: the loaded controllers and
the loops each drives (staged ones staged, rolled-back ones gone), the rollback history, the
modes, setpoints and manual values; a damaged state refuses to start, naming the file, unless
--reset-state discards it (an event says so). Real processes, SIGKILL, Zenoh on a free
loopback port; no plant (every loop is in FALLBACK from the first cycle, deterministically)."""

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fieldloop.nodes import wait_for_port
from fieldloop.remote import RemoteError, RuntimeClient
from fieldloop.runtime_state import DISCARDED_FILE, LEGACY_FILE, STATE_FILE, decode
from runtime.commands import Rollback, SelectController, SetManualOutput, SetMode, SetSetpoint
from runtime.modes import LoopMode
from tests.conftest import BASELINE, REPO, free_port

HIGH = REPO / "examples" / "boiler_pi_high_load.json"
FIRING = REPO / "examples" / "boiler_mpc_firing.json"  # a single-loop controller (FiringRate)
SEED = 20240611
KILLS = 20
RATE_HZ = 20


def _run_args(state: Path, *extra: str, coeffs: Path = BASELINE) -> list[str]:
    return [sys.executable, "-m", "fieldloop_cli.main", "run", str(coeffs), "--state-dir", str(state), *extra]


class _Runtime:
    """One life of `fieldloop run` with a Zenoh link, and a client to it."""

    def __init__(self, state: Path, port: int, channel: str, log: Path, capture: Path | None = None):
        self.port = port
        self.capture = capture
        extra = ("--capture-dir", str(capture)) if capture is not None else ()
        with open(log, "ab") as out:
            self.proc = subprocess.Popen(_run_args(state, "--zenoh", f"tcp/127.0.0.1:{port}", "--bench", "truth",
                                                   "--channel", channel, "--rate", str(RATE_HZ), "--minutes", "600",
                                                   *extra),
                                         cwd=REPO, stdout=out, stderr=subprocess.STDOUT)
        assert wait_for_port("127.0.0.1", port, 60.0), log.read_text()
        self.client = RuntimeClient("truth", connect=[f"tcp/127.0.0.1:{port}"], timeout_s=10.0)
        self.status = self._first_status()

    def _first_status(self) -> dict:
        deadline = time.monotonic() + 30.0
        while True:
            try:
                return self.client.status()
            except RemoteError:  # the session is still meeting its peer
                assert time.monotonic() < deadline and self.proc.poll() is None
                time.sleep(0.1)

    def wait_cycle(self, k: int) -> dict:
        while (status := self.client.status())["cycle"] < k:
            time.sleep(0.02)
        return status

    def kill(self) -> None:
        self.client.close()
        self.proc.kill()  # SIGKILL: no clean shutdown, no last write
        self.proc.wait(10.0)

    def stop(self) -> int:
        self.client.close()
        self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(30.0)


def _deploy(path: Path, name: str, activate: bool = True):
    return lambda client: client.deploy(path, name=name, activate=activate)


def _command(command):
    return lambda client: client.command(command)


# (what, request, accepted?): staged, single-loop and replacing deployments, rollbacks of each
# kind (one refused), modes, a manual value, a setpoint, selections.
SCRIPT = [
    ("stage high", _deploy(HIGH, "high", activate=False), True),
    ("firing takes FiringRate", _deploy(FIRING, "firing"), True),
    ("spray to MANUAL", _command(SetMode("SprayFlow", LoopMode.MANUAL)), True),
    ("spray's manual value", _command(SetManualOutput("SprayFlow", 2.5)), True),
    ("replace pid, staged", _deploy(HIGH, "pid", activate=False), True),
    ("roll pid back", _command(Rollback()), True),
    ("feedwater OFF", _command(SetMode("FeedwaterFlow", LoopMode.OFF)), True),
    ("a setpoint", _command(SetSetpoint("HeaderPressure", 6.2)), True),
    ("high drives all", _command(SelectController("high")), True),
    ("roll firing back (unloads it)", _command(Rollback()), True),
    ("roll high back while it drives", _command(Rollback()), False),
    ("pid drives all", _command(SelectController("pid")), True),
    ("roll high back (unloads it)", _command(Rollback()), True),
]


def _configuration(status: dict) -> dict:
    """What a restart must keep: everything in the status but the cycle, outputs and faults."""
    return {"controllers": status["controllers"], "setpoints": status["setpoints"], "history": status["history"],
            "loops": [{k: loop[k] for k in ("loop", "mode", "controller")} for loop in status["loops"]]}


def _last_streamed_cycle(capture: Path) -> int:
    """The last cycle whose row reached cycles.csv (a row cut by the kill does not count)."""
    lines = (capture / "cycles.csv").read_text(encoding="utf-8").splitlines()
    complete = [line for line in lines[1:] if line.count(",") == lines[0].count(",")]
    return int(complete[-1].split(",", 1)[0]) if complete else -1


@pytest.mark.slow  # 21 process lives in wall time: 40 to 80 s
def test_a_runtime_killed_at_random_cycles_comes_back_exactly_as_it_was(tmp_path):
    rng = random.Random(SEED)
    cuts = sorted(rng.choices(range(len(SCRIPT) + 1), k=KILLS - 1))  # the script's ops done in each life
    chunks = [SCRIPT[a:b] for a, b in zip([0, *cuts], [*cuts, len(SCRIPT)])]
    state, port = tmp_path / "state", free_port()
    rt = _Runtime(state, port, f"truth-{os.getpid()}", tmp_path / "runtime.log", tmp_path / "life-0")
    try:
        for life, chunk in enumerate(chunks):
            for what, request, accepted in chunk:
                answer = request(rt.client)
                assert bool(answer["accepted"]) is accepted, (what, answer)
                assert answer["persisted"] is True, (what, answer)  # on disk before the reply
            before = rt.wait_cycle(rt.client.status()["cycle"] + rng.randrange(1, 30))  # a random kill cycle
            rt.kill()
            # The streamed log lost at most one second: the cycles of the last second before the kill.
            assert _last_streamed_cycle(rt.capture) >= before["cycle"] - RATE_HZ, f"life {life}"
            rt = _Runtime(state, port, f"truth-{os.getpid()}-{life}", tmp_path / "runtime.log",
                          tmp_path / f"life-{life + 1}")
            assert _configuration(rt.status) == _configuration(before), f"life {life}, after {[c[0] for c in chunk]}"
        final = _configuration(rt.status)
        assert [c["name"] for c in final["controllers"]] == ["pid"] and final["history"] == []
        assert [loop["mode"] for loop in final["loops"]] == ["OFF", "FALLBACK", "MANUAL"]
        assert rt.stop() == 0
    finally:
        if rt.proc.poll() is None:
            rt.proc.kill()


def _short_run(state: Path, tmp_path: Path, *extra: str, coeffs: Path = BASELINE) -> subprocess.CompletedProcess:
    """Two cycles without Zenoh: the state is written, then the run ends by itself."""
    return subprocess.run(_run_args(state, "--zenoh", "off", "--channel", f"short-{os.getpid()}", "--rate", "50",
                                    "--minutes", "0.1", *extra, coeffs=coeffs),
                          cwd=REPO, capture_output=True, text=True, timeout=120)


def test_a_truncated_state_file_refuses_to_start_naming_it(tmp_path):
    state = tmp_path / "state"
    assert _short_run(state, tmp_path).returncode == 0
    path = state / STATE_FILE
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    refused = _short_run(state, tmp_path)
    assert refused.returncode != 0 and str(path) in refused.stderr and "--reset-state" in refused.stderr


def test_a_state_file_of_an_older_fieldloop_refuses_to_start_naming_it(tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    (state / LEGACY_FILE).write_bytes(HIGH.read_bytes())  # the last deployed file, staged or not: unknowable
    refused = _short_run(state, tmp_path)
    assert refused.returncode != 0 and str(state / LEGACY_FILE) in refused.stderr


def test_reset_state_starts_from_the_file_and_says_so_in_an_event(tmp_path):
    state = tmp_path / "state"
    state.mkdir()
    (state / STATE_FILE).write_text('{"format": "fieldloop.runtime_state/1", "cy')
    report = tmp_path / "runtime.json"
    started = _short_run(state, tmp_path, "--reset-state", "--report", str(report))
    assert started.returncode == 0, started.stderr
    run = json.loads(report.read_text())
    assert run["coefficients"] == "file"
    resets = [e for e in run["events"] if e["kind"] == "state_reset"]
    assert len(resets) == 1 and str(state / STATE_FILE) in resets[0]["detail"]
    assert (state / DISCARDED_FILE).exists()
    fresh = decode((state / STATE_FILE).read_bytes(), state / STATE_FILE)  # a valid state again
    assert [c.name for c in fresh.controllers] == ["pid"]
    again = _short_run(state, tmp_path, "--report", str(report))
    assert again.returncode == 0 and json.loads(report.read_text())["coefficients"] == "state"


def test_with_trusted_keys_an_unsigned_start_file_is_refused_naming_why(tmp_path):
    from protocol.signing import generate_keypair, sign_document

    key, _ = generate_keypair(tmp_path / "trusted", "ops")
    keys = ["--trusted-keys", str(tmp_path / "trusted")]
    refused = _short_run(tmp_path / "state", tmp_path, *keys)
    assert refused.returncode != 0 and f"{BASELINE}: $.signature: unsigned" in refused.stderr, refused.stderr
    signed = tmp_path / "signed.json"
    signed.write_text(json.dumps(sign_document(json.loads(BASELINE.read_text()), key)))
    assert _short_run(tmp_path / "state", tmp_path, *keys, coeffs=signed).returncode == 0
    # The state it left names only signed files: a restart with the keys takes it over.
    report = tmp_path / "runtime.json"
    again = _short_run(tmp_path / "state", tmp_path, *keys, "--report", str(report))
    assert again.returncode == 0 and json.loads(report.read_text())["coefficients"] == "state", again.stderr
    assert not [e for e in json.loads(report.read_text())["events"] if e["kind"] == "warning"]


def test_without_trusted_keys_the_runtime_warns_once_that_signatures_are_not_enforced(tmp_path):
    report = tmp_path / "runtime.json"
    assert _short_run(tmp_path / "state", tmp_path, "--report", str(report)).returncode == 0
    warnings = [e["detail"] for e in json.loads(report.read_text())["events"] if e["kind"] == "warning"]
    assert len(warnings) == 1 and "signatures are not enforced" in warnings[0]
