"""``fieldloop design mpc``: a Laguerre MPC on a simplant model or a plant file, report and file."""

from __future__ import annotations

from pathlib import Path

import click

from fieldloop_cli.plant_options import contract_options
from fieldloop_cli.report_json import write_report

from design.laguerre import (
    EstimatorError, MpcCheckError, MpcDesignError, MpcPlantError, MpcTuning, NoiseBound, NoiseModel,
    design_laguerre_mpc, quantization_sigma,
)
from design.laguerre.noise import DEFAULT_FRACTION
from design.plant_model import PlantModelError
from protocol.coefficients import CoefficientError
from protocol.errors import ProtocolError

PLANTS = ("boiler_header",)


def _floats(ctx, param, value):
    if value is None:
        return None
    try:
        return tuple(float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter(f"expected comma-separated numbers, got {value!r}") from None


def _ints(ctx, param, value):
    if value is None:
        return None
    out = []
    try:
        for part in value.split(","):
            lo, dash, hi = part.partition("-")
            out.extend(range(int(lo), int(hi) + 1) if dash else [int(lo)])
    except ValueError:
        raise click.BadParameter(f"expected integers and ranges like 0-9,12, got {value!r}") from None
    return tuple(out)


def _names(values):
    return tuple(n for v in values for n in v.split(",") if n) or None


@click.command("mpc")
@click.option("--plant", type=click.Choice(PLANTS), default=None, help="A simplant model, linearized at its operating point.")
@click.option("--plant-file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="A plant file; format 2 can be written as a coefficient file (-o), bound to its generated "
                   "contract (format 1: --report only).")
@contract_options
@click.option("--mv", "mvs", multiple=True, help="Manipulated variable (plant input name); repeat or comma-separate. Default: all.")
@click.option("--cv", "cvs", multiple=True, help="Controlled output (plant output name); repeat or comma-separate. Default: all.")
@click.option("--a", "a", callback=_floats, default="0.7", show_default=True, help="Laguerre pole per MV (one value: all).")
@click.option("--N", "N", callback=_ints, default="6", show_default=True, help="Laguerre terms per MV (one value: all).")
@click.option("--Np", "Np", type=click.IntRange(min=1), default=100, show_default=True, help="Prediction horizon, samples.")
@click.option("--R", "R", callback=_floats, default="0.3", show_default=True, help="Move weight per MV: RL = R_j I.")
@click.option("--q-weight", "q_weights", callback=_floats, default=None,
              help="Output weight per CV: Q = C' diag(w) C [default: 1 each, Q = C'C].")
@click.option("--instants", callback=_ints, default=None, metavar="0-9,12",
              help="Future samples at which u and du limits hold [default: 0..9, within Np].")
@click.option("--u-min", callback=_floats, default=None, help="Lower input limit per MV [plant default].")
@click.option("--u-max", callback=_floats, default=None, help="Upper input limit per MV [plant default].")
@click.option("--du-max", callback=_floats, default=None, help="Rate limit per MV, per sample [plant default].")
@click.option("--kf-wx", type=float, default=1.0, show_default=True, help="Kalman: process noise per plant-state increment.")
@click.option("--kf-wy", callback=_floats, default=None,
              help="Kalman: process noise per output state, one or one per CV [default: the sensor variance "
                   "q^2/12 with a sensor resolution, else 1].")
@click.option("--kf-v", callback=_floats, default=None,
              help="Kalman: measurement noise variance, one or one per CV [default: the sensor variance q^2/12 "
                   "with a sensor resolution, else 1].")
@click.option("--sensor-resolution", "resolution", default="dbc", show_default=True, metavar="dbc|off|Q,...",
              help="Quantization step of each CV's sensor (signal units): dbc = the scale of its bound DBC signal "
                   "(boiler, or a plant file's contract); off = no sensor-noise bound (a plant-file format 1 has none).")
@click.option("--noise-move-max", type=click.FloatRange(min=0, min_open=True), default=DEFAULT_FRACTION,
              show_default=True, help="Bound on the RMS move the sensor noise causes, per du_max of each MV.")
@click.option("--no-noise-fit", is_flag=True,
              help="Only check the sensor-noise bound; do not scale the Kalman process noise down to meet it.")
@click.option("--load-points", default=None, metavar="KPPH,...|off",
              help="Boiler: also require a stable plant loop with the plant linearized at the equilibria after these "
                   "header-load steps [default: -100,-30,30,100]; off: the design point only.")
@click.option("--verify-hil", is_flag=True,
              help="After the design: run the main job on the nonlinear plant over the bus, next to --against.")
@click.option("--against", "against", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
              help="Reference file for --verify-hil [default: examples/boiler_pi.json for the boiler; required "
                   "for a plant file].")
@click.option("--ts", "Ts", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Sample period, s [default: 6 for the boiler, the plant file's Ts].")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Coefficient file to write (kind laguerre_mpc), checked against the plant's DBC first.")
@click.option("--report", "report_path", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Report JSON (written on failure too).")
def design_mpc(plant, plant_file, dbc, bindings, mvs, cvs, a, N, Np, R, q_weights, instants, u_min, u_max, du_max,
               kf_wx, kf_wy, kf_v, resolution, noise_move_max, no_noise_fit, load_points, verify_hil, against, Ts,
               output, report_path) -> None:
    """Laguerre-function MPC (augmented model, Kalman estimator fitted to the sensors' noise),
    checked before it is written; --verify-hil runs it on the nonlinear plant over the bus."""
    if (plant is None) == (plant_file is None):
        raise click.UsageError("give exactly one of --plant or --plant-file")
    if (dbc or bindings) and plant_file is None:
        raise click.UsageError("--dbc and --bindings bind a --plant-file to your own DBC")
    if against is not None and not verify_hil:
        raise click.UsageError("--against is the reference of --verify-hil")
    if verify_hil and plant_file is not None and against is None:
        raise click.UsageError("--verify-hil with --plant-file needs a reference file: --against F.json")
    resolution = _resolution(resolution)
    mvs, cvs = _names(mvs), _names(cvs)
    report: dict = {"plant": plant or str(plant_file), "status": "error"}
    try:
        mpc_plant, fields_for, db, Ts = _load_plant(plant, plant_file, mvs, cvs, Ts, dbc, bindings)
        noise, bound = _noise(mpc_plant, fields_for, db, resolution, kf_wx, kf_wy, kf_v, noise_move_max,
                              not no_noise_fit, u_min, u_max, du_max)
        tuning = MpcTuning(
            a=a, N=N, Np=Np, R=R, q_weights=q_weights,
            instants=instants if instants is not None else tuple(range(min(10, Np))),
            noise=noise, noise_bound=bound,
        )
        report.update(mvs=list(mpc_plant.mv_names), cvs=list(mpc_plant.cv_names))
        points = _operating_points(plant, load_points, mpc_plant, Ts)
        result = design_laguerre_mpc(mpc_plant, tuning, points)
    except (MpcPlantError, MpcDesignError, EstimatorError, PlantModelError, ProtocolError, ValueError) as exc:
        write_report(report_path, {**report, "message": str(exc)})
        raise click.ClickException(str(exc)) from exc
    except MpcCheckError as exc:
        write_report(report_path, {**report, "status": "check_failed", "message": str(exc), "checks": exc.checks})
        raise click.ClickException(f"refusing to emit: {exc}") from exc
    report.update(status="ok", model_states=list(mpc_plant.state_names), dropped_states=list(mpc_plant.dropped_states),
                  tuning=_tuning_record(result.tuning), checks=result.checks)
    coeffs = None
    if output is not None or verify_hil:
        try:
            if fields_for is None:
                raise CoefficientError("$.bindings", "a fieldloop.plant/1 file carries no signal ranges or operating "
                                       "point; write it as fieldloop.plant/2 (docs/api.md), or give only --report")
            coeffs, sha = _emit(result, fields_for(u_min, u_max, du_max), Ts, output, db)
        except CoefficientError as exc:
            report["emit"] = {"status": "refused", "message": str(exc)}
            write_report(report_path, report)
            raise click.ClickException(f"{output or 'the design'}: {exc}") from exc
        if output is not None:
            report["emit"] = {"status": "written", "path": str(output), "sha256": sha}
    write_report(report_path, report)
    c = result.checks
    noise_note = ""
    if isinstance(c.get("sensor_noise"), dict):
        sn = c["sensor_noise"]
        noise_note = (f", sensor-noise move {max(sn['rms_move_over_du_max']):.3g} du_max RMS "
                      f"(process noise x {sn['process_noise_scale']:.3g})")
    click.echo(f"laguerre mpc {list(mpc_plant.mv_names)} -> {list(mpc_plant.cv_names)}: n_eta {result.Omega.shape[0]}, "
               f"cond(Omega) {c['omega_condition_number']:.3g}, closed loop rho {c['closed_loop_spectral_radius']:.6f}, "
               f"estimator rho {c['estimator_spectral_radius']:.6f}, plant loop rho {c['plant_loop_spectral_radius']:.6f}"
               f"{noise_note}; report {report_path}" + (f"; wrote {output} (sha256 {sha[:16]}...)" if output else ""))
    if verify_hil:
        _verify(coeffs, plant_file, dbc, bindings, against, db, report, report_path)


def _operating_points(plant, load_points, mpc_plant, Ts) -> list:
    """The boiler linearized after each header-load step of --load-points (none for a plant file)."""
    if load_points == "off" or (plant is None and load_points is None):
        return []
    if plant is None:
        raise click.UsageError("--load-points is for --plant boiler_header")
    from design.plants.boiler_mpc import LOAD_POINTS_KPPH, boiler_load_points

    loads = LOAD_POINTS_KPPH if load_points is None else _floats(None, None, load_points)
    return boiler_load_points(mpc_plant.mv_names, mpc_plant.cv_names, Ts, loads_kpph=loads)


def _resolution(value: str):
    """``"dbc"``, None (off) or a tuple of quantization steps."""
    if value in ("dbc", "off"):
        return None if value == "off" else value
    try:
        steps = tuple(float(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter(f"expected dbc, off or comma-separated numbers, got {value!r}",
                                 param_hint="--sensor-resolution") from None
    if not all(v > 0 and v < float("inf") for v in steps):
        raise click.BadParameter(f"quantization steps must be finite and > 0, got {value!r}",
                                 param_hint="--sensor-resolution")
    return steps


def _noise(mpc_plant, fields_for, db, resolution, kf_wx, kf_wy, kf_v, fraction, fit, u_min, u_max, du_max):
    """The Kalman noise model and the sensor-noise bound (None without a resolution or rate limits).

    With a resolution ``q`` per CV, the defaults of ``v`` and ``w_y`` are the rounding variance
    ``q^2 / 12``; the rate limits are the file's (plant defaults or --du-max)."""
    q = len(mpc_plant.cv_names)
    steps = rates = None
    fields = None
    if fields_for is not None:
        try:
            fields = fields_for(u_min, u_max, du_max)
        except CoefficientError:
            fields = None  # refused where the file is emitted, naming the option
    if resolution == "dbc":
        if fields is not None and db is not None:
            from protocol.database import resolve_signal

            steps = tuple(resolve_signal(db, b["signal"]).scale for b in fields["bindings"]["inputs"])
    elif resolution is not None:
        if len(resolution) == 1:
            resolution = resolution * q
        if len(resolution) != q:
            raise click.BadParameter(f"expected one value or {q} (one per CV), got {len(resolution)}",
                                     param_hint="--sensor-resolution")
        steps = resolution
    if du_max is not None:
        rates = du_max * len(mpc_plant.mv_names) if len(du_max) == 1 else du_max
    elif fields is not None:
        rates = tuple(fields["limits"]["du_max"])
    sigma = quantization_sigma(steps) if steps is not None else None
    variance = tuple(s * s for s in sigma) if sigma is not None else (1.0,)
    noise = NoiseModel(w_x=kf_wx, w_y=_one_or_tuple(kf_wy or variance), v=_one_or_tuple(kf_v or variance))
    if sigma is None or rates is None:
        return noise, None
    return noise, NoiseBound(sigma=sigma, du_max=tuple(rates), fraction=fraction, fit=fit)


def _one_or_tuple(values: tuple):
    return float(values[0]) if len(values) == 1 else tuple(values)


def _verify(coeffs, plant_file, dbc, bindings, against, db, report, report_path) -> None:
    """--verify-hil: the main job for the design and the reference; table on stdout, figures in the report."""
    from fieldloop.verify_hil import BOILER_REFERENCE, format_table, verify_boiler, verify_plant
    from protocol.coefficients import load_coefficients
    from protocol.database import resolve_signal

    try:
        if plant_file is None:
            reference = load_coefficients(against or BOILER_REFERENCE, db=db)
            verdict = verify_boiler(coeffs, reference, db)
        else:
            from fieldloop.plant import load_plant

            plant = load_plant(plant_file, dbc, bindings)
            verdict = verify_plant(plant, coeffs, load_coefficients(against, db=plant.db))
    except (CoefficientError, ProtocolError, OSError) as exc:
        report["verify_hil"] = {"status": "error", "message": str(exc)}
        write_report(report_path, report)
        raise click.ClickException(f"--verify-hil: {exc}") from exc
    report["verify_hil"] = verdict.as_dict()
    write_report(report_path, report)
    units = {}
    for b in coeffs.inputs:
        try:
            units[b.signal] = resolve_signal(db, b.signal).unit
        except ProtocolError:
            pass
    click.echo(format_table(verdict, units))
    if not verdict.no_worse:
        click.echo("warning: the design loses to the reference on the nonlinear plant in "
                   + ", ".join(v.signal for v in verdict.loops if not v.no_worse), err=True)


def _load_plant(plant, plant_file, mvs, cvs, Ts, dbc=None, bindings=None):
    """``(MpcPlant, fields_for, db, Ts)``; ``fields_for(u_min, u_max, du_max)`` gives the file's
    plant fields (None for a format-1 plant file), ``db`` the DBC it is checked against."""
    if plant_file is not None:
        return _plant_file(plant_file, mvs, cvs, Ts, dbc, bindings)
    from design.plants.boiler_mpc import CVS, MVS, boiler_mpc_fields
    from design.plants.boiler_mpc import boiler_mpc_plant
    from protocol.database import load_database
    from simplant.boiler_header import BoilerHeader

    Ts = 6.0 if Ts is None else Ts
    model = BoilerHeader()
    mvs, cvs = mvs or MVS, cvs or CVS
    mpc_plant = boiler_mpc_plant(mvs, cvs, Ts, model)

    def fields_for(u_min, u_max, du_max):
        _check_lengths(len(mvs), u_min, u_max, du_max)
        return boiler_mpc_fields(model, mvs, cvs, Ts, u_min, u_max, du_max)

    return mpc_plant, fields_for, load_database(), Ts


def _plant_file(plant_file, mvs, cvs, Ts, dbc, bindings):
    from design.laguerre.plant import from_linear_plant
    from design.plant_fields import plant_fields
    from design.plant_model import load_plant
    from fieldloop.plant import wire

    lin, desc = load_plant(plant_file)
    if desc is None:
        return from_linear_plant(lin, mvs, cvs, 6.0 if Ts is None else Ts), None, None, Ts
    if Ts is not None and Ts != desc.Ts:
        raise click.UsageError(f"--ts: the plant file's controllers run at its Ts = {desc.Ts:g} s")
    mpc_plant = from_linear_plant(lin, mvs, cvs, desc.Ts)
    db, contract = wire(desc, dbc, bindings)
    rows = [lin.output_names.index(n) for n in mpc_plant.cv_names]
    cols = [lin.input_names.index(n) for n in mpc_plant.mv_names]

    def fields_for(u_min, u_max, du_max):
        _check_lengths(len(cols), u_min, u_max, du_max)
        fields = plant_fields(desc, contract, rows, cols)
        for key, values in (("u_min", u_min), ("u_max", u_max), ("du_max", du_max)):
            if values is not None:
                fields["limits"][key] = list(values)
        return fields

    return mpc_plant, fields_for, db, desc.Ts


def _check_lengths(n, u_min, u_max, du_max) -> None:
    for name, values in (("u-min", u_min), ("u-max", u_max), ("du-max", du_max)):
        if values is not None and len(values) != n:
            raise CoefficientError(f"$.limits.{name.replace('-', '_')}",
                                   f"--{name}: expected {n} values (one per MV), got {len(values)}")


def _emit(result, fields, Ts, output, db):
    """``(coefficient set, sha256 or None)``: validated against the DBC before anything is
    written (``output`` None: not written)."""
    from design.laguerre.emit import mpc_document
    from protocol.coefficients import dump_coefficients, parse_coefficients, seal

    document = mpc_document(result, Ts, fields)
    coeffs = parse_coefficients(seal(document), db=db, source=str(output or "<design>"))
    return coeffs, (dump_coefficients(document, output) if output is not None else None)


def _tuning_record(t) -> dict:
    return {"a": list(t.a), "N": list(t.N), "Np": t.Np, "R": list(t.R), "q_weights": list(t.q_weights),
            "instants": list(t.instants), "kalman_noise": t.noise.record(),
            "noise_bound": None if t.noise_bound is None else {
                "sigma": list(t.noise_bound.sigma), "du_max": list(t.noise_bound.du_max),
                "fraction": t.noise_bound.fraction, "fit": t.noise_bound.fit}}
