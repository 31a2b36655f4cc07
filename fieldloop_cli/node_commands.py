"""``fieldloop plant`` and ``fieldloop run``: the two bench programs (thin CLI over nodes.py).
Each prints a short summary when it exits (end of --minutes, SIGTERM, Ctrl-C)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from fieldloop_cli.certs import zenoh_options, zenoh_settings
from fieldloop_cli.plant_options import plant_file_options

if TYPE_CHECKING:
    from fieldloop.nodes import PlantSummary, RuntimeSummary
    from protocol.signing import TrustedKeys
    from runtime.zenoh_link import ZenohSettings

_bus_options = [
    click.option("--bus", "interface", default="virtual", show_default=True,
                 help="python-can interface: virtual, remote (python-can-remote), socketcan; or zenoh "
                      "(plant I/O as one Zenoh sample per node and cycle)."),
    click.option("--channel", default="fieldloop", show_default=True,
                 help="Channel: a virtual channel name, ws://127.0.0.1:PORT for remote, vcan0 for socketcan; "
                      "with --bus zenoh, the plant's Zenoh endpoint to the runtime (tcp/127.0.0.1:PORT)."),
    click.option("--rate", "rate_hz", type=click.FloatRange(min=0, min_open=True), default=20.0, show_default=True,
                 help="Runtime cycles per wall second (plant time is scaled to match)."),
    click.option("--minutes", type=click.FloatRange(min=0, min_open=True), default=60.0, show_default=True,
                 help="Plant time to run; SIGTERM stops earlier, cleanly."),
    click.option("--sync", is_flag=True, help="SYNC mode: the runtime paces the plant with a SYNC frame per cycle."),
    click.option("--epoch-ns", type=int, default=None, help="Shared time.monotonic_ns() of loop time 0 (one host)."),
    click.option("--rendezvous", "rendezvous_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
                 help="Orchestrated start: write <dir>/<node>.ready when set up, take the epoch from <dir>/epoch."),
    click.option("--report", "report_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
                 help="Write the node's JSON report here at exit."),
]


def _with_bus_options(fn):
    for option in reversed(_bus_options):
        fn = option(fn)
    return fn


def _bus_database(plant_file, dbc, bindings):
    """``(db, plant)``: the DBC the node runs on, and the described plant (None: the boiler)."""
    from design.plant_model import PlantModelError
    from fieldloop.plant import load_plant
    from protocol.database import load_database
    from protocol.errors import ProtocolError

    try:
        if plant_file is not None:
            plant = load_plant(plant_file, dbc, bindings)
            return plant.db, plant
        if bindings is not None:
            raise click.UsageError("--bindings needs --plant-file")
        return load_database(dbc), None
    except (PlantModelError, ProtocolError, ValueError, OSError) as exc:
        raise click.ClickException(str(exc)) from exc


@click.command()
@click.argument("model", type=click.Choice(["boiler_header"]), required=False)
@_with_bus_options
@plant_file_options
@click.option("--ts", "Ts", type=click.FloatRange(min=0, min_open=True), default=None,
              help="The runtime's period, s (one plant exchange per period) [default: 6 for the boiler, the plant "
                   "file's Ts].")
@click.option("--load-step", "load_steps", multiple=True, metavar="MIN:KPPH",
              help="Header load step of KPPH at plant minute MIN (repeatable).")
@click.option("--disturbance", "disturbances", multiple=True, metavar="INPUT:DELTA@MIN",
              help="--plant-file: a load step added to a plant input at a plant minute (repeatable).")
@click.option("--watchdog", "watchdog_s", type=float, default=30.0, show_default=True,
              help="Plant seconds without actuator frames before the safe values (0: off).")
@click.option("--safe", "safe", multiple=True, metavar="SIGNAL=VALUE", default=None,
              help="Actuator value on watchdog trip (others hold) [default: FiringRate=0.3 for the boiler].")
@click.option("--start-minute", type=float, default=0.0, help="Plant time to start at (a restarted node).")
@click.option("--zenoh-connect", "zenoh_connect", default=None, help="Zenoh endpoint for the presence token.")
@click.option("--bench", default="default", show_default=True)
@zenoh_options("plant")
def plant(model, interface, channel, rate_hz, minutes, sync, epoch_ns, rendezvous_dir, report_path, plant_file, dbc,
          bindings, Ts, load_steps, disturbances, watchdog_s, safe, start_minute, zenoh_connect, bench, zenoh_config,
          certs_dir) -> None:
    """Run a simulated plant as a bus node in wall time (one of the bench's programs): the
    boiler (MODEL boiler_header, the default) or your own (--plant-file)."""
    from fieldloop.hil import BusConfig, BusOpenError
    from fieldloop_cli.hil_plant import parse_timed
    from fieldloop.nodes import PlantProcessConfig, StopFlag, rendezvous, run_plant, write_report
    from simplant.node import LoadStep
    from simplant.plant_scenario import InputStep

    if model is not None and plant_file is not None:
        raise click.UsageError("give MODEL or --plant-file, not both")
    settings = zenoh_settings(zenoh_config, certs_dir)
    if plant_file is None and disturbances:
        raise click.UsageError("--disturbance needs --plant-file (the boiler takes --load-step)")
    db, described = _bus_database(plant_file, dbc, bindings)
    if described is not None and Ts is not None and Ts != described.desc.Ts:
        raise click.UsageError(f"--ts: the plant file's controllers run at its Ts = {described.desc.Ts:g} s")
    Ts = (6.0 if described is None else described.desc.Ts) if Ts is None else Ts
    if safe is None:
        safe = () if described is not None else ("FiringRate=0.3",)
    inputs = [] if described is None else [(n, 60.0 * m, d) for n, d, m in
                                           (parse_timed(spec, "--disturbance") for spec in disturbances)]

    steps = []
    for spec in load_steps:
        try:
            minute, kpph = (float(v) for v in spec.split(":"))
        except ValueError:
            raise click.BadParameter(f"{spec!r}: expected MIN:KPPH", param_hint="--load-step") from None
        steps.append(LoadStep(60.0 * minute, kpph))
    safe_u = {}
    for spec in safe:
        name, _, value = spec.partition("=")
        try:
            safe_u[name] = float(value)
        except ValueError:
            raise click.BadParameter(f"{spec!r}: expected SIGNAL=VALUE", param_hint="--safe") from None
    config = PlantProcessConfig(Ts=Ts, rate_hz=rate_hz, minutes=minutes, load_steps=tuple(steps), sync=sync,
                                watchdog_s=watchdog_s or None, safe_u=safe_u, epoch_ns=epoch_ns,
                                start_s=60.0 * start_minute, rendezvous=rendezvous(rendezvous_dir, "plant"),
                                bench=bench, zenoh=settings, plant=described,
                                input_steps=tuple(InputStep(t, n, d) for n, t, d in inputs))
    stop = StopFlag()
    token = _presence(zenoh_connect, bench, "plant", settings)
    try:
        report, summary = run_plant(BusConfig(interface, channel), db, config, stop.event)
    except (BusOpenError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    finally:
        if token is not None:
            token[1].undeclare()
            token[0].close()
    write_report(report_path, report)
    _echo_plant_summary(summary, report_path)


@click.command()
@click.argument("coeff_file", type=click.Path(dir_okay=False, exists=True, path_type=Path))
@_with_bus_options
@plant_file_options
@click.option("--zenoh", "zenoh_listen", default="tcp/127.0.0.1:7447", show_default=True,
              help="Zenoh endpoint to listen on for deploy/status/commands/telemetry; 'off' for none.")
@click.option("--bench", default="default", show_default=True)
@click.option("--state-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Persist the runtime's state here on every change (loaded controllers and the loops each "
                   "drives, the rollback history, loop modes, setpoints) and take it over exactly after a restart; "
                   "a damaged state refuses to start.")
@click.option("--reset-state", is_flag=True,
              help="Discard the state in --state-dir (kept aside as runtime_state.discarded.json) and start from "
                   "COEFF_FILE.")
@click.option("--trusted-keys", "trusted_keys", type=click.Path(file_okay=False, exists=True, path_type=Path),
              default=None, help="Directory of trusted public keys (*.pub): COEFF_FILE, the persisted state's files "
                                 "and every deployment must be signed by one of them.")
@click.option("--capture-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Write the bus traffic (bus.asc, bus.log: python-can writers) and cycles.csv here.")
@click.option("--can-key", "can_key", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
              help="AES-128 key file (32 hex digits) that authenticates CAN commands: each RuntimeCommand must be "
                   "followed by its RuntimeCommandAuth frame; forged and replayed ones are refused and counted.")
@click.option("--supervisor", "supervisor_path", type=click.Path(dir_okay=False, exists=True, path_type=Path),
              default=None, help="Supervisor policy TOML (runtime/config.py).")
@zenoh_options("runtime")
@click.option("--allow-operator", "operators", multiple=True, metavar="NAME",
              help="An operator allowed to send commands, deployments and status queries (repeatable): a "
                   "certificate common name [default with --certs or --zenoh-config: fieldloop-operator]; others "
                   "are refused and logged.")
def run(coeff_file, interface, channel, rate_hz, minutes, sync, epoch_ns, rendezvous_dir, report_path, plant_file,
        dbc, bindings, zenoh_listen, bench, state_dir, reset_state, trusted_keys, capture_dir, can_key,
        supervisor_path, zenoh_config, certs_dir, operators) -> None:
    """Run the runtime against a plant over the bus in wall time (one of the bench's programs),
    on the boiler's DBC, the one generated from --plant-file, or --dbc."""
    from fieldloop.hil import BusConfig, BusOpenError
    from fieldloop.nodes import RuntimeProcessConfig, StopFlag, rendezvous, run_runtime, write_report
    from protocol.coefficients import CoefficientError
    from protocol.errors import ProtocolError
    from runtime.config import SupervisorConfig, load_supervisor_config

    if reset_state and state_dir is None:
        raise click.UsageError("--reset-state needs --state-dir")
    settings = zenoh_settings(zenoh_config, certs_dir, operators)
    db, _ = _bus_database(plant_file, dbc, bindings)
    trusted = _trusted_keys(trusted_keys)

    try:
        supervisor = load_supervisor_config(supervisor_path) if supervisor_path else SupervisorConfig()
    except ProtocolError as exc:
        raise click.ClickException(str(exc)) from exc
    config = RuntimeProcessConfig(
        rate_hz=rate_hz, minutes=minutes, sync=sync, bench=bench, state_dir=state_dir, epoch_ns=epoch_ns,
        zenoh_listen=() if zenoh_listen == "off" else (zenoh_listen,), supervisor=supervisor,
        rendezvous=rendezvous(rendezvous_dir, "runtime"), capture_dir=capture_dir, reset_state=reset_state,
        trusted=trusted, zenoh=settings, can_key=can_key,
    )
    stop = StopFlag()
    try:
        report, summary = run_runtime(coeff_file, BusConfig(interface, channel), db, config, stop.event)
    except CoefficientError as exc:  # the start file (a persisted one is a StateFileError, naming itself)
        raise click.ClickException(f"{coeff_file}: {exc}") from exc
    except (BusOpenError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    except OSError as exc:  # a state or capture directory it cannot write
        raise click.ClickException(f"{exc.filename or 'a file'}: {exc.strerror or exc}") from exc
    write_report(report_path, report)
    _echo_runtime_summary(summary, report_path)


def _trusted_keys(directory: Path | None) -> TrustedKeys | None:
    """The trusted keys in ``directory``, or None: the runtime's event log then says that
    signatures are not enforced, and so does a terminal (a captured stderr keeps only the
    summary lines)."""
    if directory is None:
        if sys.stderr.isatty():
            from fieldloop.nodes import UNSIGNED_WARNING

            click.echo(f"warning: {UNSIGNED_WARNING}", err=True)
        return None
    from protocol.errors import ConfigurationError
    from protocol.signing import TrustedKeys

    try:
        return TrustedKeys.load(directory)
    except ConfigurationError as exc:
        raise click.ClickException(str(exc)) from exc


def _echo_runtime_summary(s: RuntimeSummary, report_path: Path | None) -> None:
    click.echo(f"runtime: {s.cycles} cycles, {s.overruns} overruns ({s.skipped_deadlines} deadlines skipped), "
               f"lateness p50 {s.lateness_p50_s * 1e6:.0f} us  p99 {s.lateness_p99_s * 1e6:.0f} us  "
               f"max {s.lateness_max_s * 1e6:.0f} us")
    click.echo(f"frames tx {s.frames_tx}  rx {s.frames_rx}  integrity errors {s.integrity_errors}  "
               f"faults {s.faults}  mode changes {s.mode_changes}")
    click.echo("final modes: " + ", ".join(f"{loop} {mode}" for loop, mode in s.final_modes))
    _echo_files(s.files, report_path)


def _echo_plant_summary(s: PlantSummary, report_path: Path | None) -> None:
    click.echo(f"plant: {s.exchanges} exchanges, plant time {s.start_s:.1f} -> {s.plant_time_s:.1f} s, "
               f"frames tx {s.frames_tx}  rx {s.frames_rx}, faults injected {s.faults_injected} "
               f"({s.frames_corrupted} frames corrupted), watchdog trips {s.watchdog_trips}")
    _echo_files((), report_path)


def _echo_files(files: tuple[Path, ...], report_path: Path | None) -> None:
    written = [*files, *([report_path] if report_path is not None else [])]
    if written:
        click.echo("wrote " + ", ".join(str(p) for p in written))


def _presence(endpoint: str | None, bench: str, node: str, settings: ZenohSettings):
    """A Zenoh liveliness token for this node (None without an endpoint)."""
    if not endpoint:
        return None
    import zenoh

    from protocol import keys
    from runtime.zenoh_link import ZenohConfigError, zenoh_failure

    try:
        key = keys.alive_key(bench, node)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--bench") from exc
    endpoints = settings.endpoints([endpoint])
    try:
        session = settings.open(node, connect=[endpoint])
    except (zenoh.ZError, ZenohConfigError) as exc:
        raise click.ClickException(zenoh_failure(exc, endpoints)) from exc
    try:
        return session, session.liveliness().declare_token(key)
    except zenoh.ZError as exc:
        session.close()
        raise click.ClickException(zenoh_failure(exc, endpoints)) from exc
