"""``fieldloop design mpc``: a Laguerre MPC on a simplant model or a plant file, report and file."""

from __future__ import annotations

from pathlib import Path

import click

from fieldloop_cli.plant_options import contract_options
from fieldloop_cli.report_json import write_report

from design.laguerre import (
    EstimatorError, MpcCheckError, MpcDesignError, MpcPlantError, MpcTuning, NoiseModel, design_laguerre_mpc,
)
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
@click.option("--kf-wy", type=float, default=1.0, show_default=True, help="Kalman: process noise per output state.")
@click.option("--kf-v", type=float, default=1.0, show_default=True, help="Kalman: measurement noise.")
@click.option("--ts", "Ts", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Sample period, s [default: 6 for the boiler, the plant file's Ts].")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Coefficient file to write (kind laguerre_mpc), checked against the plant's DBC first.")
@click.option("--report", "report_path", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Report JSON (written on failure too).")
def design_mpc(plant, plant_file, dbc, bindings, mvs, cvs, a, N, Np, R, q_weights, instants, u_min, u_max, du_max,
               kf_wx, kf_wy, kf_v, Ts, output, report_path) -> None:
    """Laguerre-function MPC (augmented model, Kalman estimator), checked before it is written."""
    if (plant is None) == (plant_file is None):
        raise click.UsageError("give exactly one of --plant or --plant-file")
    if (dbc or bindings) and plant_file is None:
        raise click.UsageError("--dbc and --bindings bind a --plant-file to your own DBC")
    mvs, cvs = _names(mvs), _names(cvs)
    report: dict = {"plant": plant or str(plant_file), "status": "error"}
    try:
        mpc_plant, fields_for, db, Ts = _load_plant(plant, plant_file, mvs, cvs, Ts, dbc, bindings)
        tuning = MpcTuning(
            a=a, N=N, Np=Np, R=R, q_weights=q_weights,
            instants=instants if instants is not None else tuple(range(min(10, Np))),
            noise=NoiseModel(kf_wx, kf_wy, kf_v),
        )
        report.update(mvs=list(mpc_plant.mv_names), cvs=list(mpc_plant.cv_names))
        result = design_laguerre_mpc(mpc_plant, tuning)
    except (MpcPlantError, MpcDesignError, EstimatorError, PlantModelError, ProtocolError, ValueError) as exc:
        write_report(report_path, {**report, "message": str(exc)})
        raise click.ClickException(str(exc)) from exc
    except MpcCheckError as exc:
        write_report(report_path, {**report, "status": "check_failed", "message": str(exc), "checks": exc.checks})
        raise click.ClickException(f"refusing to emit: {exc}") from exc
    report.update(status="ok", model_states=list(mpc_plant.state_names), dropped_states=list(mpc_plant.dropped_states),
                  tuning=_tuning_record(result.tuning), checks=result.checks)
    if output is not None:
        try:
            if fields_for is None:
                raise CoefficientError("$.bindings", "a fieldloop.plant/1 file carries no signal ranges or operating "
                                       "point; write it as fieldloop.plant/2 (docs/api.md), or give only --report")
            sha = _emit(result, fields_for(u_min, u_max, du_max), Ts, output, db)
        except CoefficientError as exc:
            report["emit"] = {"status": "refused", "message": str(exc)}
            write_report(report_path, report)
            raise click.ClickException(f"{output}: {exc}") from exc
        report["emit"] = {"status": "written", "path": str(output), "sha256": sha}
    write_report(report_path, report)
    c = result.checks
    click.echo(f"laguerre mpc {list(mpc_plant.mv_names)} -> {list(mpc_plant.cv_names)}: n_eta {result.Omega.shape[0]}, "
               f"cond(Omega) {c['omega_condition_number']:.3g}, closed loop rho {c['closed_loop_spectral_radius']:.6f}, "
               f"estimator rho {c['estimator_spectral_radius']:.6f}, plant loop rho {c['plant_loop_spectral_radius']:.6f}; "
               f"report {report_path}" + (f"; wrote {output} (sha256 {sha[:16]}...)" if output else ""))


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


def _emit(result, fields, Ts, output, db) -> str:
    """Validate against the DBC before anything is written; returns the sha256."""
    from design.laguerre.emit import mpc_document
    from protocol.coefficients import dump_coefficients, parse_coefficients, seal

    document = mpc_document(result, Ts, fields)
    parse_coefficients(seal(document), db=db, source=str(output))
    return dump_coefficients(document, output)


def _tuning_record(t) -> dict:
    return {"a": list(t.a), "N": list(t.N), "Np": t.Np, "R": list(t.R), "q_weights": list(t.q_weights),
            "instants": list(t.instants), "kalman_noise": {"w_x": t.noise.w_x, "w_y": t.noise.w_y, "v": t.noise.v}}
