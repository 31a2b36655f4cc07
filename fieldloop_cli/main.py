"""``fieldloop`` command line: thin wrappers over the library (cantools style)."""

from __future__ import annotations

import dataclasses
import importlib
import json
import sys
import warnings
from pathlib import Path

import click

from fieldloop.shipped import find_file
from fieldloop_cli.certs import zenoh_options, zenoh_settings
from fieldloop_cli.plant_options import plant_file_options

DEFAULT_COEFFS = "examples/boiler_pi.json"


def _default_coeffs_path() -> Path:
    return find_file(DEFAULT_COEFFS)


class LazyGroup(click.Group):
    """A group whose subcommands live in other modules and are imported only when run (the
    pattern of click's documentation), so `fieldloop run` never imports cvxpy or scipy, and
    `fieldloop --help` imports none of them: ``lazy`` maps a name to ``("module:attribute",
    short help)``, the help being the command's own first sentence (a test holds them equal)."""

    def __init__(self, *args, lazy: dict[str, tuple[str, str]] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self.lazy = dict(lazy or {})

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(super().list_commands(ctx)) | set(self.lazy))

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name in self.lazy:
            module, attribute = self.lazy[name][0].split(":")
            return getattr(importlib.import_module(module), attribute)
        return super().get_command(ctx, name)

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = []
        limit = formatter.width - 6 - max((len(n) for n in self.list_commands(ctx)), default=0)
        for name in self.list_commands(ctx):
            if name in self.lazy:
                rows.append((name, click.Command(name, help=self.lazy[name][1]).get_short_help_str(limit)))
            else:
                command = super().get_command(ctx, name)
                if command is not None and not command.hidden:
                    rows.append((name, command.get_short_help_str(limit)))
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


@click.group(cls=LazyGroup, lazy={
    "analyze": ("fieldloop_cli.analyze:analyze",
                'Offline analysis of plants (no coefficient file is written).'),
    "drill": ("fieldloop_cli.drill_scenario:drill",
              'Drills: failure drills from a scenario file (fieldloop drill drills/NAME.toml), and the'),
    "deploy": ("fieldloop_cli.ops:deploy",
               'Deploy a coefficient file into a running loop; exit 1 if the runtime refuses it.'),
    "status": ("fieldloop_cli.ops:status",
               'The running configuration: controllers and hashes, loop modes and faults, setpoints.'),
    "command": ("fieldloop_cli.ops:command",
                "Send one operator command and print the runtime's answer; exit 1 if refused."),
    "plant": ("fieldloop_cli.node_commands:plant",
              "Run a simulated plant as a bus node in wall time (one of the bench's programs): the"),
    "run": ("fieldloop_cli.node_commands:run",
            "Run the runtime against a plant over the bus in wall time (one of the bench's programs),"),
    "replay": ("fieldloop_cli.replay:replay",
               'Re-run COEFFS.json on a recorded bus capture LOG (.asc, .blf, candump .log) and compare'),
    "monitor": ("fieldloop_cli.monitor:monitor",
                'Live view of a bench over Zenoh: signals with units, loop modes and faults, cycle'),
    "dbc": ("fieldloop_cli.dbc_command:dbc",
            'Write the DBC of a described plant: its sensor, actuator and feedback frames (E2E'),
    "import": ("fieldloop_cli.import_command:import_group",
               'Import models from other tools.'),
    "keys": ("fieldloop_cli.keys:keys",
             'Ed25519 key pairs that sign coefficient files (fieldloop sign, verify, --trusted-keys).'),
    "sign": ("fieldloop_cli.keys:sign",
             'Sign a sealed coefficient file; its content and sha256 stay as they are.'),
    "verify": ("fieldloop_cli.keys:verify",
               'Check that COEFF_FILE is signed by a trusted key: exit 0 printing the key id if it is'),
    "certs": ("fieldloop_cli.certs:certs",
              'Bench TLS identities for Zenoh: a CA and a key and certificate per role (--certs DIR).'),
})
@click.version_option(package_name="fieldloop")
def cli() -> None:
    """Design controllers offline and prove them on a fieldbus."""


@cli.command()
@click.option("--coeffs", "coeffs_path", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help=f"Coefficient file [default: {DEFAULT_COEFFS}].")
@click.option("--minutes", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Plant time to simulate [default: 60; with --plant-file, long enough for every step].")
@click.option("--load-step", "load_step_kpph", type=float, default=30.0, show_default=True,
              help="Header load step, kpph.")
@click.option("--load-step-at", "load_step_minute", type=float, default=10.0, show_default=True,
              help="Plant time of the load step, min.")
@click.option("--bus", "interface", default="inproc", show_default=True,
              help="inproc (fieldloop's in-process bus: frames shared, not copied per receiver), or a python-can "
                   "interface (virtual, socketcan, ...).")
@click.option("--channel", default="fieldloop", show_default=True, help="python-can channel (e.g. vcan0).")
@click.option("--clock", type=click.Choice(["virtual", "wall"]), default="virtual", show_default=True,
              help="virtual: lock-step, deterministic; wall: absolute deadlines on the monotonic clock.")
@click.option("--rate", "rate_hz", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Wall clock only: cycles per wall second (plant time is scaled to match).")
@click.option("--spin", "spin_s", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="Wall clock only: final busy-wait before each deadline, s.")
@click.option("--overrun", "overrun_policy", type=click.Choice(["skip", "late"]), default="skip",
              show_default=True, help="What a cycle that misses the next deadline does.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("hil-out"),
              show_default=True, help="Directory for cycles.csv and hil.png.")
@click.option("--no-plot", is_flag=True, help="Skip the PNG.")
@click.option("--report-html", "html_dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Also write a self-contained HTML report (DIR/index.html: plots, figures, events, files).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of the table.")
@click.option("--zenoh", "zenoh_listen", default="tcp/127.0.0.1:7447", show_default=True,
              help="Zenoh peer endpoint the runtime listens on for deploy/status/commands; 'off' for none.")
@click.option("--bench", default="default", show_default=True, help="Bench name in the Zenoh keys.")
@click.option("--freeze-output", default=None, metavar="SIGNAL@MIN",
              help="Loop failure: the actuator SIGNAL (e.g. FiringRate) holds its value from plant minute MIN, "
                   "unnoticed by the supervisor.")
@click.option("--accept-marginal", is_flag=True,
              help='Override: load a controller declared "marginal, accepted as is" (with a warning).')
@click.option("--trusted-keys", "trusted_dir", type=click.Path(file_okay=False, exists=True, path_type=Path),
              default=None, help="Load the coefficient file only if signed by a key in DIR (*.pub); "
                                 "the in-process boiler run.")
@click.option("--scenario", type=click.Choice(["load-step", "fuel-economy", "fleet"]), default="load-step",
              show_default=True,
              help="fuel-economy: the multi-boiler header, three strategies (PI baseline, off-gas master PI, "
                   "Laguerre MPC) on a compressed plant day with an off-gas shortfall and on the thesis's "
                   "100 kpph step (docs/fuel_economy.md). fleet: --boilers boilers as plant and runtime "
                   "processes on Zenoh, each runtime owning its boilers' loops (docs/scale.md).")
@click.option("--day-hours", type=click.FloatRange(min=0.5, max=24.0), default=None,
              help="--scenario fuel-economy: plant hours the 24-hour day runs in [default: 4, compressed; "
                   "24: the whole day, about a minute per strategy].")
@click.option("--boilers", type=click.IntRange(min=1, max=1000), default=100, show_default=True,
              help="--scenario fleet: boilers (three loops each).")
@click.option("--runtimes", type=click.IntRange(min=1), default=4, show_default=True,
              help="--scenario fleet: runtime processes, each owning a block of boilers.")
@click.option("--plant-processes", type=click.IntRange(min=1), default=None,
              help="--scenario fleet: plant processes [default: --runtimes].")
@click.option("--kill-runtime", type=click.IntRange(min=0), default=None, metavar="R",
              help="--scenario fleet: SIGKILL runtime R after a second: its boilers' actuators go to their safe "
                   "values, the other boilers keep their figures.")
@click.option("--processes", is_flag=True,
              help="Run the CAN server, the plant and the runtime as separate processes in wall time.")
@click.option("--bench-file", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
              help="With --processes: a bench TOML (examples/benches/one_host.toml).")
@plant_file_options
@click.option("--step", "steps", multiple=True, metavar="OUTPUT:DELTA@MIN",
              help="--plant-file: a setpoint step (output's unit) at a plant minute; repeat. Default: 10 %% "
                   "of range on each output in turn.")
@click.option("--disturbance", "disturbances", multiple=True, metavar="INPUT:DELTA@MIN",
              help="--plant-file: a load step added to a plant input (its unit) at a plant minute; repeat.")
@zenoh_options("runtime")
def hil(coeffs_path, minutes, load_step_kpph, load_step_minute, interface, channel, clock, rate_hz,
        spin_s, overrun_policy, out_dir, no_plot, html_dir, as_json, zenoh_listen, bench, freeze_output, accept_marginal,
        trusted_dir, scenario, day_hours, boilers, runtimes, plant_processes, kill_runtime, processes, bench_file, plant_file, dbc,
        bindings, steps, disturbances, zenoh_config, certs_dir) -> None:
    """A plant + coefficient file over CAN in one process: the boiler (the main job), or your own
    plant with --plant-file."""
    from fieldloop.boiler import HilConfig, run_hil
    from fieldloop.hil import BusConfig, BusOpenError, RunConfig
    from fieldloop_cli.hil_output import print_table, write_reports
    from fieldloop_cli.progress import progress
    from protocol.coefficients import CoefficientError, MarginalControllerWarning
    from protocol.database import load_database, resolve_signal
    from protocol.errors import ProtocolError
    from runtime.slot import CoefficientSlot

    zenoh = None if zenoh_config is None and certs_dir is None else zenoh_settings(zenoh_config, certs_dir)
    if zenoh_config is not None and (processes or bench_file):
        raise click.UsageError("--processes takes --certs (each node its own identity), not one --zenoh-config")
    if trusted_dir is not None and (plant_file is not None or processes or bench_file or scenario != "load-step"):
        # Refused rather than ignored: those runs load their files elsewhere, unchecked.
        raise click.UsageError("--trusted-keys is for the in-process boiler run (no --plant-file, --processes, "
                               "--bench-file or --scenario)")
    if html_dir is not None and (processes or bench_file or scenario != "load-step"):
        raise click.UsageError("--report-html is for the in-process run (the process bench writes its own reports)")
    if plant_file is not None:
        from fieldloop_cli.hil_plant import hil_plant, parse_timed

        if processes:
            if steps:
                raise click.UsageError("--processes --plant-file takes --disturbance load steps; --step (a setpoint "
                                       "command) is for the in-process run (or send one: fieldloop command)")
            if (dbc is None) != (bindings is None):
                raise click.UsageError("--dbc and --bindings go together")
            _plant_processes(plant_file, coeffs_path, minutes, rate_hz, bench, disturbances, out_dir, as_json,
                             dbc, bindings, certs_dir)
            return
        if bench_file or scenario != "load-step" or freeze_output:
            raise click.UsageError("--plant-file takes no --bench-file, --scenario or --freeze-output")
        _check_wall_options(clock, rate_hz, spin_s)
        run = RunConfig(clock=clock, rate_hz=rate_hz, spin_s=spin_s, overrun_policy=overrun_policy,
                        zenoh_listen=() if zenoh_listen == "off" else (zenoh_listen,), bench=bench, zenoh=zenoh)
        hil_plant(plant_file, coeffs_path, dbc, bindings, [parse_timed(s, "--step") for s in steps],
                  [parse_timed(s, "--disturbance") for s in disturbances], minutes, BusConfig(interface, channel),
                  run, out_dir, no_plot, html_dir, as_json, accept_marginal)
        return
    if steps or disturbances or dbc or bindings:
        raise click.UsageError("--step, --disturbance, --dbc and --bindings need --plant-file")
    minutes = 60.0 if minutes is None else minutes

    if scenario == "fleet":
        from fieldloop_cli.hil_fleet import hil_fleet

        hil_fleet(boilers, runtimes, plant_processes, kill_runtime, minutes, coeffs_path,
                  (load_step_minute, load_step_kpph), out_dir, as_json)
        return

    if scenario == "fuel-economy":
        from fieldloop.fuel_economy import format_table, run_fuel_economy

        fuel = run_fuel_economy(out_dir=out_dir, minutes=minutes, day_hours=day_hours)
        click.echo(json.dumps(fuel.as_dict(), indent=2) if as_json else
                   f"{format_table(fuel)}\n\nwrote {', '.join(fuel.files.values())}")
        return

    if processes or bench_file:
        _hil_processes(coeffs_path, minutes, load_step_kpph, load_step_minute, rate_hz, bench, bench_file,
                       out_dir, as_json, certs_dir)
        return

    _check_wall_options(clock, rate_hz, spin_s)
    if load_step_kpph and load_step_minute >= minutes:
        click.echo(f"warning: the load step at minute {load_step_minute:g} is at or after the end of "
                   f"the run ({minutes:g} min); no disturbance will act (see --load-step-at)", err=True)
    db = load_database()
    path = coeffs_path or _default_coeffs_path()
    trusted = _trusted_keys(trusted_dir)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", MarginalControllerWarning)
            coeffs = CoefficientSlot(db, accept_marginal=accept_marginal, trusted=trusted).load(path)
    except CoefficientError as exc:
        raise click.ClickException(f"{path}: {exc}") from exc
    for w in caught:
        click.echo(f"warning: {w.message}", err=True)
    config = HilConfig(
        minutes=minutes, load_step_kpph=load_step_kpph, load_step_minute=load_step_minute,
        clock=clock, rate_hz=rate_hz, spin_s=spin_s, overrun_policy=overrun_policy,
        zenoh_listen=() if zenoh_listen == "off" else (zenoh_listen,), bench=bench,
        capture=(str(out_dir / "bus.asc"), str(out_dir / "bus.log")),
        **_freeze(freeze_output),
    )
    out_dir.mkdir(parents=True, exist_ok=True)
    try:
        with progress("HIL cycles", enabled=not as_json) as report_progress:
            report, log = run_hil(coeffs, db, BusConfig(interface, channel),
                                  dataclasses.replace(config, progress=report_progress, zenoh=zenoh))
    except (BusOpenError, ProtocolError) as exc:
        raise click.ClickException(str(exc)) from exc
    log.write_csv(out_dir / "cycles.csv")
    write_reports(report, log, db, coeffs, path, f"boiler, {load_step_kpph:g} kpph step at minute {load_step_minute:g}",
                  None if no_plot else out_dir / "hil.png", html_dir)
    if as_json:
        click.echo(json.dumps(report.as_dict()))
        return
    units = [resolve_signal(db, b.signal).unit or "1" for b in coeffs.inputs]
    print_table(report, units, out_dir, no_plot)


def _trusted_keys(trusted_dir: Path | None):
    """The keys of --trusted-keys; without it, the one warning that signatures are not enforced."""
    if trusted_dir is None:
        click.echo("warning: coefficient signatures are not enforced (pass --trusted-keys DIR)", err=True)
        return None
    from protocol.errors import ConfigurationError
    from protocol.signing import TrustedKeys

    try:
        return TrustedKeys.load(trusted_dir)
    except ConfigurationError as exc:
        raise click.BadParameter(str(exc), param_hint="--trusted-keys") from exc


def _check_wall_options(clock, rate_hz, spin_s) -> None:
    if rate_hz is not None and clock != "wall":
        raise click.UsageError("--rate needs --clock wall (virtual time runs as fast as it can)")
    if spin_s and clock != "wall":
        raise click.UsageError("--spin needs --clock wall")


def _freeze(spec: str | None) -> dict:
    if spec is None:
        return {}
    signal, _, minute = spec.partition("@")
    if signal not in ("FeedwaterFlow", "FiringRate", "SprayFlow"):
        raise click.BadParameter(f"{signal!r}: one of FeedwaterFlow, FiringRate, SprayFlow", param_hint="--freeze-output")
    try:
        return {"freeze_output": signal, "freeze_minute": float(minute or 0.0)}
    except ValueError:
        raise click.BadParameter(f"{spec!r}: expected SIGNAL@MIN", param_hint="--freeze-output") from None


def _plant_processes(plant_file, coeffs_path, minutes, rate_hz, bench, disturbances, out_dir, as_json,
                     dbc=None, bindings=None, certs=None) -> None:
    """``--processes --plant-file``: CAN server, your plant and the runtime as processes; the
    scenario is the --disturbance load steps (setpoints stay at the operating point)."""
    from fieldloop.process_bench import BenchSpec
    from protocol.coefficients import CoefficientError, load_coefficients

    if coeffs_path is None:
        raise click.UsageError("--plant-file needs --coeffs (e.g. from fieldloop design pid --plant-file)")
    try:
        Ts = load_coefficients(coeffs_path).Ts
    except CoefficientError as exc:
        raise click.ClickException(f"{coeffs_path}: {exc}") from exc
    spec = BenchSpec(coeffs=coeffs_path, minutes=minutes or 10.0, rate_hz=rate_hz or 20.0, Ts=Ts, bench=bench,
                     load_steps=(), safe=(), plant_file=find_file(plant_file).resolve(),
                     disturbances=tuple(disturbances), dbc=dbc and dbc.resolve(),
                     bindings=bindings and bindings.resolve(), certs=certs and certs.resolve())
    _run_bench(spec, out_dir, as_json)


def _hil_processes(coeffs_path, minutes, load_step_kpph, load_step_minute, rate_hz, bench, bench_file, out_dir,
                   as_json, certs=None) -> None:
    from fieldloop.bench_file import load_bench_file
    from fieldloop.process_bench import BenchSpec

    if bench_file:
        try:
            spec = load_bench_file(bench_file)
        except (OSError, ValueError) as exc:
            raise click.ClickException(str(exc)) from exc
    else:
        spec = BenchSpec(coeffs=coeffs_path or _default_coeffs_path(), minutes=minutes, rate_hz=rate_hz or 20.0,
                         bench=bench, load_steps=((load_step_minute, load_step_kpph),) if load_step_kpph else ())
    if certs is not None:  # the children are started with their own role's identity from DIR
        spec = dataclasses.replace(spec, certs=certs.resolve())
    _run_bench(spec, out_dir, as_json)


def _run_bench(spec, out_dir, as_json) -> None:
    from fieldloop.process_bench import run_process_bench

    try:
        report = run_process_bench(spec, out_dir)
    except RuntimeError as exc:
        raise click.ClickException(str(exc)) from exc
    if as_json:
        click.echo(json.dumps(report))
    else:
        from fieldloop_cli.hil_output import print_bench

        print_bench(report, out_dir)
    if report["runtime_exit"] != 0 or report["cleanup"]["alive_children"] or report["cleanup"]["bound_ports"]:
        sys.exit(1)


@cli.command()
@click.argument("coeff_files", nargs=-1, required=True, type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option("--minutes", type=click.FloatRange(min=0, min_open=True), default=60.0, show_default=True)
@click.option("--load-step", "load_step_kpph", type=float, default=30.0, show_default=True)
@click.option("--load-step-at", "load_step_minute", type=float, default=10.0, show_default=True)
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("compare-out"),
              show_default=True, help="Directory for compare.png (every loop, all files overlaid).")
@click.option("--no-plot", is_flag=True, help="Skip the overlay plot.")
def compare(coeff_files, minutes, load_step_kpph, load_step_minute, out_dir, no_plot) -> None:
    """Run the main job for each coefficient file; print a Markdown table per loop (IAE, max |e|,
    final e) and write an overlay plot. Rows are named by file, or by path where names collide."""
    from fieldloop.boiler import HilConfig
    from fieldloop.compare import compare as compare_runs, markdown, overlay
    from protocol.coefficients import CoefficientError, load_coefficients
    from protocol.database import load_database

    db = load_database()
    files = []
    for path in coeff_files:
        try:
            files.append((path, load_coefficients(path, db=db)))
        except CoefficientError as exc:
            raise click.ClickException(f"{path}: {exc}") from exc
    config = HilConfig(minutes=minutes, load_step_kpph=load_step_kpph, load_step_minute=load_step_minute)
    runs = compare_runs(files, db, config)
    click.echo(markdown(runs, db))
    if not no_plot:
        out_dir.mkdir(parents=True, exist_ok=True)
        overlay(runs, db, out_dir / "compare.png",
                f"fieldloop compare: boiler, {load_step_kpph:g} kpph step at minute {load_step_minute:g}")
        click.echo(f"wrote {out_dir / 'compare.png'}")


@cli.group(cls=LazyGroup, lazy={
    "lmi": ("fieldloop_cli.design_lmi:design_lmi",
            'Robust decentralized / overlapping LMI synthesis (cvxpy), checked independently.'),
    "mu": ("fieldloop_cli.design_mu:design_mu",
           "Independent loops (or blocks) on Gtilde's (block) diagonal, certified by mu(E) in the"),
    "mpc": ("fieldloop_cli.design_mpc:design_mpc",
            "Laguerre-function MPC (augmented model, Kalman estimator fitted to the sensors' noise),"),
    "pid": ("fieldloop_cli.design_pid:design_pid",
            "Discrete PI/PID loops as one state-space coefficient file: the boiler's, or one PI per"),
    "multi-boiler-pi": ("fieldloop_cli.design_multi_boiler:design_multi_boiler_pi",
                        "The multi-boiler header's PI sets as one coefficient file each."),
    "multi-boiler-mpc": ("fieldloop_cli.design_multi_boiler:design_multi_boiler_mpc",
                         "The fuel-economy scenario's Laguerre MPC (CO firing-rate master), designed against a PI"),
})
def design() -> None:
    """Offline design tools that emit coefficient files."""


@design.command("thesis")
@click.option("--controller", type=click.Choice(["ch3-overlapping", "ch4-z-domain"]), default="ch3-overlapping",
              show_default=True,
              help="ch3-overlapping: the continuous partial-overlapping controller; ch4-z-domain: the printed "
                   "K(z) (Ts = 6 s; unstable as printed, see --declare).")
@click.option("--declare", type=click.Choice(["as-computed", "stable", "marginal"]), default="as-computed",
              show_default=True, help="ch4-z-domain: how the file declares its stability ('marginal': "
                                      "\"marginal, accepted as is\", which loads only with --accept-marginal).")
@click.option("--ts", "Ts", type=click.FloatRange(min=0, min_open=True), default=6.0, show_default=True)
@click.option("--discretize", "discretization", default="zoh", show_default=True, metavar="zoh|tustin|tustin-prewarp:W")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), required=True)
def design_thesis(controller, declare, Ts, discretization, output) -> None:
    """A controller printed in the thesis, discretized into a coefficient file (for comparison runs)."""
    from design.plants.boiler_io import boiler_fields
    from design.plants.boiler_thesis import CH4_TS, ch3_partial_overlapping, ch4_z_domain
    from design.lti_emit import EmitError, anti_windup_gain, discrete_document, lti_document
    from protocol.coefficients import MARGINAL, CoefficientError, dump_coefficients
    from simplant.boiler_header import BoilerHeader

    if controller == "ch4-z-domain":
        k = ch4_z_domain()
        try:
            Kaw, aw = anti_windup_gain(k["A"], k["B"], k["C"], k["D"])
        except EmitError as exc:
            raise click.ClickException(str(exc)) from exc
        document = discrete_document(k["A"], k["B"], k["C"], k["D"], Kaw, aw, CH4_TS,
                                     boiler_fields(BoilerHeader(), CH4_TS), plant="boiler_header",
                                     design_method="thesis-ch4-z-domain",
                                     design={"source": "thesis chapter 4, the z-domain controller as printed",
                                             "convention": "u = K(z) (setpoint - y)"})
        if declare != "as-computed":
            document["controller"]["declared_stable"] = True if declare == "stable" else MARGINAL
        try:
            digest = dump_coefficients(document, output, accept_marginal=declare == "marginal")
        except CoefficientError as exc:
            raise click.ClickException(f"not written: {exc}") from exc
        rho = document["metadata"]["design"]["controller_spectral_radius"]
        click.echo(f"wrote {output} (sha256 {digest[:16]}...), printed K(z); spectral radius {rho:.6g}")
        return

    try:
        document = lti_document(
            ch3_partial_overlapping(), Ts, discretization, boiler_fields(BoilerHeader(), Ts),
            plant="boiler_header", design_method="thesis-ch3-partial-overlapping",
            design={"source": "thesis chapter 3, the partial-overlapping controller", "convention": "u = K(s) (y - y0)"},
        )
    except (EmitError, ValueError) as exc:
        raise click.ClickException(str(exc)) from exc
    digest = dump_coefficients(document, output)
    click.echo(f"wrote {output} (sha256 {digest[:16]}...), {discretization} at Ts = {Ts:g} s")


def main() -> None:  # pragma: no cover - console entry for `python -m`
    cli(prog_name="fieldloop")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
