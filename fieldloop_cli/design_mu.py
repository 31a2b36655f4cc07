"""``fieldloop design mu``: the independent design by the mu interaction measure, with its certificate."""

from __future__ import annotations

from pathlib import Path

import click

from fieldloop_cli.plant_options import contract_options
from fieldloop_cli.progress import progress
from fieldloop_cli.report_json import write_report

from design.lti_emit import EmitError
from design.mu.approximation import ApproximationError
from design.mu.blocks import BlocksError
from design.mu.independent import IndependentDesignError
from design.mu.interaction import InteractionError
from design.mu.loop_design import LoopDesignError
from design.plant_model import PlantModelError

PLANTS = ("boiler_header",)
MU_PROGRESS = "mu design"  # units: mu grid points and candidate tunings; on stderr (no --json here)
_ERRORS = (PlantModelError, ApproximationError, BlocksError, InteractionError, LoopDesignError,
           IndependentDesignError, EmitError, ValueError, ArithmeticError)


@click.command("mu")
@click.option("--plant", type=click.Choice(PLANTS), default=None, help="A simplant model, linearized at its operating point.")
@click.option("--plant-file", type=click.Path(dir_okay=False, exists=True, path_type=Path), default=None,
              help="A plant file (continuous, square; loops paired by its subsystems); format 2 can be "
                   "written as a coefficient file (-o), bound to its generated contract.")
@contract_options
@click.option("--ts", "Ts", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Sample period of the discrete controller, s [default: 6 for the boiler, the plant file's Ts].")
@click.option("--margin", type=click.FloatRange(min=0, max=1, max_open=True), default=0.05, show_default=True,
              help="Design margin: |htilde_i| <= (1 - margin) c_H.")
@click.option("--points", type=click.IntRange(min=10), default=200, show_default=True, help="Grid points.")
@click.option("--blocks", "blocks_text", default=None, metavar="'1,2;3'",
              help="Multi-loop blocks for a --plant-file: 1-based loop numbers (loop i = output i), ',' inside "
                   "a block, ';' between blocks [default: one SISO loop per output].")
@click.option("-o", "--output", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Coefficient file to write (the boiler, or a fieldloop.plant/2 file).")
@click.option("--report", "report_path", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Report JSON (written on failure too).")
@click.option("--centralized", is_flag=True,
              help="Instead: the centralized full-MIMO LQG comparison controller for the same plant (boiler_header).")
def design_mu(plant, plant_file, dbc, bindings, Ts, margin, points, blocks_text, output, report_path,
              centralized) -> None:
    """Independent loops (or blocks) on Gtilde's (block) diagonal, certified by mu(E) in the z-domain.

    Integral action where the interaction bound allows it (mu(E(0)) <= 1 - margin); otherwise
    loops without it, whose steady-state offsets the report states."""
    if (plant is None) == (plant_file is None):
        raise click.UsageError("give exactly one of --plant or --plant-file")
    if blocks_text is not None and plant_file is None:
        raise click.UsageError("--blocks applies to a --plant-file")
    if (dbc or bindings) and plant_file is None:
        raise click.UsageError("--dbc and --bindings bind a --plant-file to your own DBC")
    if centralized and plant != "boiler_header":
        raise click.UsageError("--centralized is available for --plant boiler_header")
    if plant_file is None and Ts is None:
        Ts = 6.0
    report = {"plant": plant or str(plant_file), "Ts": Ts, "margin": margin}
    try:
        if centralized:
            from design.plants.boiler_mu import centralized_document
            from protocol.coefficients import dump_coefficients

            document = centralized_document(Ts)
            report.update(status="designed", design=document["metadata"]["design"])
            if output is not None:
                report["emit"] = {"status": "written", "path": str(output), "sha256": dump_coefficients(document, output)}
            write_report(report_path, report)
            click.echo(f"centralized LQG: closed-loop spectral radius "
                       f"{document['metadata']['design']['checks']['closed_loop_spectral_radius']:.6f}; report {report_path}"
                       + (f"; wrote {output}" if output else ""))
            return
        if plant == "boiler_header":
            from design.plants.boiler_mu import mu_document
            from protocol.coefficients import dump_coefficients

            with progress(MU_PROGRESS) as report_progress:
                document, design = mu_document(Ts, points, margin, progress=report_progress)
            names = tuple(b["name"] for b in document["bindings"]["inputs"])
            report.update(status="certified", **design.report(names),
                          certificate_from_emitted=document["metadata"]["design"]["certificate"])
            if output is not None:
                sha = dump_coefficients(document, output)
                report["emit"] = {"status": "written", "path": str(output), "sha256": sha}
        else:
            from design.mu.blocks import LoopBlocks
            from design.mu.emit import independent_document
            from design.mu.independent import design_independent
            from design.mu.interaction import Pairing, paired_system
            from design.plant_fields import plant_fields
            from design.plant_model import load_plant
            from fieldloop.plant import wire
            from protocol.coefficients import MARGINAL, dump_coefficients

            lin, desc = load_plant(plant_file)
            if output is not None and desc is None:
                raise EmitError("a fieldloop.plant/1 file carries no signal ranges or operating point; write it "
                                "as fieldloop.plant/2 (docs/api.md) for a runnable file, or give only --report")
            if desc is not None:
                if Ts is not None and Ts != desc.Ts:
                    raise click.UsageError(f"--ts: the plant file's controllers run at its Ts = {desc.Ts:g} s")
                Ts = desc.Ts
            elif Ts is None:
                raise click.UsageError("--ts: a fieldloop.plant/1 file has no sample period; give the "
                                       "controller's, e.g. --ts 1")
            report["Ts"] = Ts
            G = paired_system(lin)
            blocks = None if blocks_text is None else LoopBlocks.parse(blocks_text, G.D.shape[0])
            ranges = None if desc is None else [(s.unit, s.minimum, s.maximum) for s in desc.outputs]
            if output is None:
                with progress(MU_PROGRESS) as report_progress:
                    design = design_independent(G, Ts, lin.output_names, margin=margin, points=points, blocks=blocks,
                                                progress=report_progress)
                report.update(status="certified", **design.report(lin.output_names, ranges))
            else:
                pairing = Pairing.from_plant(lin)
                fields = plant_fields(desc, wire(desc, dbc, bindings)[1], range(len(desc.outputs)), pairing.inputs)
                with progress(MU_PROGRESS) as report_progress:
                    document, design = independent_document(G, lin.output_names, fields, desc.name, Ts, points,
                                                            margin, blocks=blocks, ranges=ranges,
                                                            progress=report_progress)
                report.update(status="certified", **design.report(lin.output_names, ranges),
                              certificate_from_emitted=document["metadata"]["design"]["certificate"])
                marginal = document["controller"]["declared_stable"] == MARGINAL
                report["emit"] = {"status": "written", "path": str(output),
                                  "sha256": dump_coefficients(document, output, accept_marginal=marginal),
                                  "declared_stable": document["controller"]["declared_stable"],
                                  "needs_accept_marginal": marginal}
    except _ERRORS as exc:
        write_report(report_path, {**report, "status": "error", "message": str(exc)})
        raise click.ClickException(str(exc)) from exc
    write_report(report_path, report)
    cert = report.get("certificate_from_emitted") or report["certificate"]
    click.echo(f"mu design: certified; min (c_H - sigma_max(Htilde)) {cert['min_cH_minus_sigma_max_Htilde']:.4g} "
               f"at {cert['w_at_min']:.3g} rad/s; DIC mu(E(0)) {cert['dic']['mu_E0_upper']:.4g}; "
               f"loop failures certified {sum(f['holds'] for f in cert['loop_failure'])}/{len(cert['loop_failure'])}; "
               f"report {report_path}" + (f"; wrote {output}" if output else ""))
    integral = report.get("integral_action")
    if integral is not None and not integral["allowed"]:
        offsets = ", ".join(f"{o['loop']} {o['offset_design_loop']:.3g} (full loop {o['offset_full_loop']:.3g})"
                            for o in report["steady_state_offsets"])
        click.echo(f"no integral action: {integral['reason']}; offsets per unit setpoint step: {offsets}")
    if report.get("emit", {}).get("needs_accept_marginal"):
        click.echo("the controller is unstable by design (the plant's RHP poles need it without integral action): "
                   "declared 'marginal, accepted as is'; run it with --accept-marginal")
