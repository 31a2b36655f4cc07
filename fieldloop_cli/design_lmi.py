"""``fieldloop design lmi``: LMI synthesis on a simplant model or a plant file, report and file."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import click

from fieldloop_cli.progress import progress
from fieldloop_cli.report_json import write_report

from design.discretize import DiscretizeError
from design.lmi.api import ITERATIVE, METHODS, synthesize
from design.lmi.common import SynthesisCheckError, SynthesisError
from design.lmi.regions import PoleRegion
from design.lti_emit import EmitError
from design.integral import with_integrators
from design.plant_lmi import plant_lmi_document
from design.plant_model import PlantModelError
from fieldloop.plant import wire
from fieldloop_cli.plant_options import contract_options
from protocol.coefficients import dump_coefficients
from protocol.errors import ProtocolError
from protocol.strict_json import StrictJsonError, read_strict_json

PLANTS = ("boiler_header",)
RECIPES = ("plain", "boiler")


def _structure(ctx, param, value):
    """``"100;011;001"``: one row per input, one 0/1 digit per measurement."""
    if value is None:
        return None
    rows = [r.strip() for r in value.split(";")]
    if not rows or any(not r or set(r) - {"0", "1"} for r in rows) or len({len(r) for r in rows}) != 1:
        raise click.BadParameter(f"expected rows of 0/1 digits separated by ';' (e.g. 100;011;001), got {value!r}")
    return tuple(tuple(int(c) for c in r) for r in rows)


def _region(ctx, param, value):
    if value is None:
        return None
    try:
        return PoleRegion.parse(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from exc


@click.command("lmi")
@click.option("--plant", type=click.Choice(PLANTS), default=None, help="A simplant model, linearized at its operating point.")
@click.option("--plant-file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="A fieldloop.plant/1 JSON file.")
@contract_options
@click.option("--method", type=click.Choice(METHODS), required=True,
              help="structured-hinf: load rejection by a structured gain; needs the plant file's "
                   "disturbance channel, or --recipe boiler.")
@click.option("--region", callback=_region, default=None, metavar="A_MIN,ZETA,W_NMAX",
              help="Closed-loop (controller) pole region; '-' leaves a field free.")
@click.option("--observer-region", callback=_region, default=None, metavar="A_MIN,ZETA,W_NMAX",
              help="Observer pole region (method observer).")
@click.option("--max-iterations", type=click.IntRange(min=1), default=None,
              help="Iteration limit: method overlapping (default 50), structured-hinf (default 200; "
                   "the boiler recipe's: design.plants.boiler_hinf.MAX_ITERATIONS).")
@click.option("--gain-bound", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Bound on every |K_ij| (method structured-hinf; without one the bound can buy "
                   "arbitrarily large gains).")
@click.option("--ts", "Ts", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Sample period of the coefficient file, s [default: 6 for the boiler, the plant file's Ts].")
@click.option("--integral/--no-integral", default=True, show_default=True,
              help="--plant-file with -o, methods dof and observer: add one measured integrator per output "
                   "(offset-free tracking; design/integral.py).")
@click.option("--discretize", "discretization", default="tustin", show_default=True,
              metavar="zoh|tustin|tustin-prewarp:W", help="Discretization of the controller.")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Coefficient file to write (plants with signal bindings only).")
@click.option("--report", "report_path", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Report JSON (written on failure too).")
@click.option("--structure", callback=_structure, default=None, metavar="ROWS",
              help="Gain mask, rows = inputs separated by ';', columns = measurements (e.g. 100;011;001); "
                   "overrides the plant's. Methods dof and overlapping.")
@click.option("--overlap-start", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
              help="--recipe boiler --method structured-hinf with an overlapping --structure: start the "
                   "overlapping stage from the winning start gain stored in this coefficient file "
                   "(examples/boiler_hinf_overlapping.json) instead of exploring five starts.")
@click.option("--recipe", type=click.Choice(RECIPES), default="plain", show_default=True,
              help="boiler: the boiler_header designs with integral action (docs/lmi.md): --method dof "
                   "(design/plants/boiler_lmi.py, one region per loop) or structured-hinf (design/plants/boiler_hinf.py).")
def design_lmi(plant, plant_file, dbc, bindings, method, region, observer_region, max_iterations, gain_bound, Ts,
               discretization, output, report_path, structure, overlap_start, integral, recipe) -> None:
    """Robust decentralized / overlapping LMI synthesis (cvxpy), checked independently."""
    if (plant is None) == (plant_file is None):
        raise click.UsageError("give exactly one of --plant or --plant-file")
    if (dbc or bindings) and plant_file is None:
        raise click.UsageError("--dbc and --bindings bind a --plant-file to your own DBC")
    if gain_bound is not None and (method != "structured-hinf" or recipe == "boiler"):
        raise click.UsageError("--gain-bound applies to --method structured-hinf without a recipe "
                               "(the boiler recipe sets its own)")
    if overlap_start is not None and not (recipe == "boiler" and method == "structured-hinf"):
        raise click.UsageError("--overlap-start applies to --recipe boiler --method structured-hinf")
    if plant_file is None and Ts is None:
        Ts = 6.0
    if recipe == "boiler" and method == "structured-hinf":
        _boiler_hinf(plant, region, observer_region, structure, Ts, discretization, output, report_path,
                     max_iterations, overlap_start)
        return
    if recipe == "boiler":
        if max_iterations is not None:
            raise click.UsageError("--max-iterations: the boiler dof recipe does not iterate")
        _boiler_recipe(plant, method, region, observer_region, structure, Ts, discretization, output, report_path)
        return
    try:
        lin, fields, desc = _load_plant(plant, plant_file, Ts, dbc, bindings)
        if structure is not None:
            lin = replace(lin, structure=structure)
    except (PlantModelError, ProtocolError, ValueError) as exc:
        raise click.ClickException(f"{plant_file or plant}: {exc}") from exc
    if desc is not None and Ts is not None and Ts != desc.Ts:
        raise click.UsageError(f"--ts: the plant file's controllers run at its Ts = {desc.Ts:g} s")
    integral = bool(integral and desc is not None and output is not None and method in ("dof", "observer"))
    options = {}
    if method == "overlapping":
        options["max_iterations"] = 50 if max_iterations is None else max_iterations
    if method == "structured-hinf" and max_iterations is not None:
        options["max_iterations"] = max_iterations
    if gain_bound is not None:
        options["gain_bound"] = gain_bound
    report = {"plant": lin.name, "method": method,
              "region": region.as_dict() if region else None,
              "observer_region": observer_region.as_dict() if observer_region else None}
    try:
        with progress("LMI iterations") as report_progress:  # on stderr: no design command has --json
            result = synthesize(with_integrators(lin) if integral else lin, method, region, observer_region,
                                progress=report_progress, **options)
    except SynthesisCheckError as exc:
        write_report(report_path, {**report, "status": "check_failed", "message": str(exc)})
        raise click.ClickException(str(exc)) from exc
    except SynthesisError as exc:
        write_report(report_path, {**report, "status": "error", "message": str(exc)})
        raise click.ClickException(str(exc)) from exc
    report.update(result.report())
    if result.status not in ("optimal", "converged", "certified"):
        write_report(report_path, report)
        raise click.ClickException(f"{method}: {result.status}: {result.message}")
    if output is not None:
        try:
            if desc is not None:
                document = plant_lmi_document(desc, fields, lin, result, method, discretization, integral)
                sha = dump_coefficients(document, output)
            else:
                sha = _emit(lin, result, fields, method, Ts, discretization, output)
        except (EmitError, DiscretizeError, SynthesisCheckError, ValueError) as exc:
            report["emit"] = {"status": "refused", "message": str(exc)}
            write_report(report_path, report)
            raise click.ClickException(f"{output}: {exc}") from exc
        report["emit"] = {"status": "written", "path": str(output), "sha256": sha,
                          "Ts": desc.Ts if desc is not None else Ts, "discretization": discretization,
                          "integral_action": integral}
    write_report(report_path, report)
    alpha = ", ".join("-" if a is None else f"{a:.4g}" for a in result.alpha)
    bound = result.checks.get("hinf_bound")
    iterations = f" after {result.iterations} iteration(s)" if method in ITERATIVE else ""
    click.echo(f"{method}: {result.status}{iterations}; alpha per subsystem [{alpha}]; "
               + (f"||T_zw||_inf bound {bound:.4g} (start {result.checks['start_hinf']:.4g}); " if bound else "")
               + f"max Re(closed loop) {result.checks.get('closed_loop_max_real', float('nan')):.4g}; "
               f"{result.solver} {result.solve_time_s:.2f} s; report {report_path}"
               + (f"; wrote {output}" if output else ""))


def _boiler_recipe(plant, method, region, observer_region, structure, Ts, discretization, output, report_path):
    """``--recipe boiler``: design/plants/boiler_lmi.py's dof design, its checks, and the file."""
    from design.plants.boiler_lmi import BoilerLmiRecipe, boiler_lmi_document, synthesize_boiler

    if plant != "boiler_header" or method != "dof":
        raise click.UsageError("--recipe boiler designs the boiler_header plant with --method dof "
                               "(the partial overlap is --structure 100;011;001)")
    if region is not None or observer_region is not None:
        raise click.UsageError("--recipe boiler sets one region per loop (design.plants.boiler_lmi.LOOP_REGIONS); "
                               "--region applies to the plain recipe")
    recipe = BoilerLmiRecipe() if structure is None else BoilerLmiRecipe(structure=structure)
    report = {"plant": plant, "method": method, "recipe": recipe.as_dict()}
    try:
        design = synthesize_boiler(recipe)
    except SynthesisError as exc:  # includes SynthesisCheckError
        write_report(report_path, {**report, "status": "check_failed" if isinstance(exc, SynthesisCheckError) else "error",
                             "message": str(exc)})
        raise click.ClickException(str(exc)) from exc
    report.update(design.result.report())
    if design.result.status != "optimal":
        write_report(report_path, report)
        raise click.ClickException(f"{method}: {design.result.status}: {design.result.message}")
    report["real_controller"] = {k: v.tolist() for k, v in design.controller.items()}
    report["real_checks"] = design.checks
    if output is not None:
        try:
            document = boiler_lmi_document(design, Ts, discretization)
            sha = dump_coefficients(document, output)
        except (SynthesisError, EmitError, DiscretizeError, ValueError) as exc:
            report["emit"] = {"status": "refused", "message": str(exc)}
            write_report(report_path, report)
            raise click.ClickException(f"{output}: {exc}") from exc
        report["emit"] = {"status": "written", "path": str(output), "sha256": sha, "Ts": Ts,
                          "discretization": discretization,
                          "discrete_closed_loop_spectral_radius":
                              document["metadata"]["design"]["discrete_closed_loop_spectral_radius"]}
    write_report(report_path, report)
    alpha = ", ".join("-" if a is None else f"{a:.4g}" for a in design.result.alpha)
    click.echo(f"dof (boiler recipe): alpha per subsystem [{alpha}]; real closed loop max Re "
               f"{design.checks['real_closed_loop_max_real']:.4g} 1/s; {design.result.solver} "
               f"{design.result.solve_time_s:.2f} s; report {report_path}" + (f"; wrote {output}" if output else ""))


def _boiler_hinf(plant, region, observer_region, structure, Ts, discretization, output, report_path,
                 max_iterations=None, overlap_start=None):
    """``--recipe boiler --method structured-hinf``: design/plants/boiler_hinf.py, its checks, the file."""
    from design.plants import boiler_hinf
    from design.plants.boiler_lmi import DECENTRALIZED

    if plant != "boiler_header":
        raise click.UsageError("--recipe boiler designs --plant boiler_header")
    if region is not None or observer_region is not None:
        raise click.UsageError(f"--method structured-hinf sets its decay ({boiler_hinf.A_MIN} 1/s); no --region")
    structure = DECENTRALIZED if structure is None else structure
    if overlap_start is not None and structure == DECENTRALIZED:
        raise click.UsageError("--overlap-start needs an overlapping --structure (e.g. 100;011;001)")
    report = {"plant": plant, "method": "structured-hinf", "structure": [list(r) for r in structure]}
    try:
        starts = None if overlap_start is None else [boiler_hinf.stored_start(read_strict_json(overlap_start))]
        with progress("LMI iterations") as report_progress:  # every run, one total
            design = boiler_hinf.synthesize(structure, progress=report_progress,
                                            max_iterations=max_iterations or boiler_hinf.MAX_ITERATIONS,
                                            overlap_starts_from=starts)
        document = boiler_hinf.boiler_hinf_document(design, Ts, discretization) if output is not None else None
    except (SynthesisError, EmitError, DiscretizeError, StrictJsonError) as exc:
        write_report(report_path, {**report, "status": "check_failed" if isinstance(exc, SynthesisCheckError) else "error",
                                   "message": str(exc)})
        raise click.ClickException(str(exc)) from exc
    r = design.result
    report.update({
        "status": r.status, "gamma": r.gamma, "hinf": r.hinf, "baseline_hinf": design.baseline_hinf,
        "iterations": r.iterations, "history": list(r.history), "solver": r.solver, "solve_time_s": r.solve_time_s,
        "checks": r.checks, "real_checks": design.checks,
        "controller": {k: v.tolist() for k, v in design.controller.items()},
        "decentralized_start": None if design.decentralized is None else {
            "gamma": design.decentralized.gamma, "hinf": design.decentralized.hinf,
            "iterations": design.decentralized.iterations, "status": design.decentralized.status},
    })
    if document is not None:
        sha = dump_coefficients(document, output)
        report["emit"] = {"status": "written", "path": str(output), "sha256": sha, "Ts": Ts,
                          "discretization": discretization,
                          "discrete_closed_loop_spectral_radius":
                              document["metadata"]["design"]["discrete_closed_loop_spectral_radius"]}
    write_report(report_path, report)
    click.echo(f"structured-hinf (boiler recipe): {r.status} after {r.iterations} iterations; load-to-error bound "
               f"{r.gamma:.4g} (PI baseline {design.baseline_hinf:.4g}); real closed loop max Re "
               f"{design.checks['real_closed_loop_max_real']:.4g} 1/s; report {report_path}"
               + (f"; wrote {output}" if output else ""))


def _load_plant(plant, plant_file, Ts, dbc=None, bindings=None):
    """``(plant, fields, description)``: for a format-2 plant file ``fields`` is its generated
    bus contract (the plant's signals), for format 1 None (report only)."""
    from design.plant_model import boiler_header_plant, load_plant

    if plant_file is not None:
        lin, desc = load_plant(plant_file)
        return lin, (None if desc is None else wire(desc, dbc, bindings)[1]), desc
    from design.plants.boiler_io import boiler_fields
    from simplant.boiler_header import BoilerHeader

    return boiler_header_plant(), boiler_fields(BoilerHeader(), Ts), None


def _emit(lin, result, fields, method, Ts, discretization, output) -> str:
    from design.lti_emit import lti_document, with_design_plant
    from design.plant_lmi import bus_plant

    if fields is None:
        raise EmitError("a fieldloop.plant/1 file carries no signal ranges or operating point; write it as "
                        "fieldloop.plant/2 (docs/api.md) for a runnable file, or give only --report")
    if method == "static-sf":
        raise EmitError("static state feedback needs every state on the bus; the plant's frames carry "
                        "only its outputs (use dof, observer or overlapping)")
    # A dynamic controller (dof, observer) carries Ak..Dk; a static one (overlapping) only K.
    document = lti_document(
        result.controller, Ts, discretization, fields, plant=lin.name, design_method=f"lmi-{method}",
        design={"alpha": list(result.alpha), "checks": result.checks, "solver": result.solver},
    )
    return dump_coefficients(with_design_plant(document, bus_plant(lin, Ts)), output)
