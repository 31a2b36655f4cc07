"""Decentralized PI for any described plant: the pairing, SIMC tuning per pair (or the user's
tunings by loop name), the whole-loop check, and the coefficient document.

Pairing, in order of precedence: the pairs given (``output name -> input name``); the plant
file's subsystems when each owns exactly one output and one input; else the steady-state
relative gain array (Bristol): of all one-to-one pairings of a square plant, the one whose RGA
elements are all positive and closest to 1 (sum of ``|lambda - 1|``), refused when every pairing
has a negative element (integral control on such a pairing cannot be stable with the other
loops both closed and open).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence

import numpy as np

from design.lti_emit import discrete_document
from design.pid import PidTuning, decentralized_pid
from design.mu.interaction import rga as interaction_rga
from design.plant_fields import plant_fields
from design.plant_model import LinearPlant
from design.simc import SimcError, discrete_plant, steady_state_gain, tune
from protocol.bus_contract import BusContract
from protocol.plant_file import PlantDescription

MAX_RGA_SIZE = 8  # 8! = 40320 pairings: exhaustive search stays well under a second


def rga(gain: np.ndarray) -> np.ndarray:
    """The relative gain array of a square steady-state gain matrix (design.mu.interaction's,
    equilibrated first)."""
    return interaction_rga(np.asarray(gain, complex)[None])[0].real  # a real gain has a real RGA


def rga_pairing(gain: np.ndarray) -> tuple[tuple[int, int], ...]:
    """``((output, input), ...)`` by the RGA rule of the module docstring."""
    p, m = gain.shape
    if p != m:
        raise SimcError("pair", f"the plant has {p} outputs and {m} inputs: give the pairs (--pair OUTPUT:INPUT)")
    if p > MAX_RGA_SIZE:
        raise SimcError("pair", f"{p} loops: give the pairs (--pair OUTPUT:INPUT); the RGA search stops at {MAX_RGA_SIZE}")
    if not np.isfinite(np.linalg.cond(gain)) or np.linalg.cond(gain) > 1e12:
        raise SimcError("pair", "the steady-state gain matrix is singular: no pairing controls every output")
    lam = rga(gain)
    best, best_score = None, math.inf
    for perm in itertools.permutations(range(p)):
        values = lam[np.arange(p), perm]
        if np.any(values <= 0):
            continue
        score = float(np.sum(np.abs(values - 1.0)))
        if score < best_score:
            best, best_score = perm, score
    if best is None:
        raise SimcError("pair", "every pairing has a negative relative gain: decentralized integral control "
                                "does not suit this plant (use design lmi or mu)")
    return tuple((i, int(j)) for i, j in enumerate(best))


def named_pairs(desc: PlantDescription, pairs: Mapping[str, str]) -> tuple[tuple[int, int], ...]:
    """``{output name: input name}`` as indices; each output and input at most once."""
    outputs = [s.name for s in desc.outputs]
    inputs = [s.name for s in desc.inputs]
    result = []
    for out, inp in pairs.items():
        if out not in outputs:
            raise SimcError("pair", f"no plant output {out!r}; outputs: {', '.join(outputs)}")
        if inp not in inputs:
            raise SimcError("pair", f"no plant input {inp!r}; inputs: {', '.join(inputs)}")
        result.append((outputs.index(out), inputs.index(inp)))
    if len({j for _, j in result}) != len(result):
        raise SimcError("pair", "an input is paired with two outputs")
    return tuple(result)


def subsystem_pairs(subsystems) -> tuple[tuple[int, int], ...] | None:
    """The pairs the plant file's subsystems give, or None unless each owns one output and one
    input (and there is more than one subsystem)."""
    if len(subsystems) < 2 or any(len(s.outputs) != 1 or len(s.inputs) != 1 for s in subsystems):
        return None
    return tuple((s.outputs[0], s.inputs[0]) for s in subsystems)


def plant_pid_document(desc: PlantDescription, contract: BusContract, A, B, C, D, time: str,
                       pairs: Sequence[tuple[int, int]], tunings: Mapping[str, PidTuning] | None = None) -> dict:
    """The (unsealed) coefficient document: one PI per pair, SIMC-tuned except for the loops
    ``tunings`` names (by plant output name), checked on the whole discrete loop. ``A..D``:
    the linear plant with any delays already as states (:func:`design.plant_model.load_plant`)."""
    Ts = desc.Ts
    names = [desc.outputs[i].name for i, _ in pairs]
    unknown = set(tunings or {}) - set(names)
    if unknown:
        raise SimcError("loop", f"no loop {sorted(unknown)[0]!r}; loops: {', '.join(names)}")
    given = dict(tunings or {})
    simc = tune(A, B, C, D, time, Ts, pairs, fixed={k: given[n] for k, n in enumerate(names) if n in given})
    loops = simc.loops
    chosen = [loop.tuning for loop in loops]
    rho = simc.closed_loop_spectral_radius
    ctrl = decentralized_pid(chosen, Ts)
    design = {
        "pairing": [{"output": desc.outputs[i].name, "input": desc.inputs[j].name} for i, j in pairs],
        "loops": {name: {"Kp": t.Kp, "Ti": t.Ti if math.isfinite(t.Ti) else "inf", "Td": t.Td, "N": t.N,
                         "tuned_by": "SIMC" if l.model else "user",
                         "fopdt": None if l.model is None else {"k": l.model.k, "tau_s": l.model.tau,
                                                                "theta_s": l.model.theta},
                         "tau_c_s": l.tau_c}
                  for name, t, l in zip(names, chosen, loops)},
        "simc_detuning": simc.detuning,
        "checks": {"closed_loop_spectral_radius": rho},
        "discretization": "backward rectangle integral, backward-difference filtered derivative",
    }
    fields = plant_fields(desc, contract, [i for i, _ in pairs], [j for _, j in pairs])
    return discrete_document(ctrl.A, ctrl.B, ctrl.C, ctrl.D, ctrl.Kaw, "Hanus conditioning, Kaw = B D^-1 per loop",
                             Ts, fields, plant=desc.name, design_method="pid", design=design,
                             design_plant=_bound_plant(discrete_plant(A, B, C, D, time, Ts), pairs))


def _bound_plant(plant: tuple, pairs: Sequence[tuple[int, int]]) -> tuple:
    """The plant between the controller's outputs (plant inputs) and measurements (plant
    outputs), in the file's binding order; the other inputs held at the operating point."""
    A, B, C, D = plant
    rows, cols = [i for i, _ in pairs], [j for _, j in pairs]
    return A, B[:, cols], C[rows, :], D[np.ix_(rows, cols)]


def choose_pairs(desc: PlantDescription, plant: LinearPlant, pairs: Mapping[str, str] | None = None
                 ) -> tuple[tuple[tuple[int, int], ...], str, np.ndarray | None]:
    """The pairing, where it came from (``pairs`` by name, the plant file's subsystems, or the
    steady-state RGA: module docstring) and, for the last, the RGA it was chosen on."""
    if pairs:
        return named_pairs(desc, pairs), "given", None
    from_subsystems = subsystem_pairs(plant.subsystems)
    if from_subsystems is not None:
        return from_subsystems, "subsystems", None
    gain = steady_state_gain(plant.A_nominal, plant.B, plant.C, plant.D, plant.time)
    return rga_pairing(gain), "rga", rga(gain)


def plant_pid(desc: PlantDescription, plant: LinearPlant, contract: BusContract,
              pairs: Mapping[str, str] | None = None, tunings: Mapping[str, PidTuning] | None = None) -> dict:
    """The PI coefficient document for a described plant and its linear model ``plant`` (from
    :func:`design.plant_model.load_plant`: delays as states, a callable plant linearized)."""
    chosen, source, lam = choose_pairs(desc, plant, pairs)
    document = plant_pid_document(desc, contract, plant.A_nominal, plant.B, plant.C, plant.D, plant.time, chosen,
                                  tunings)
    document["metadata"]["design"]["pairing_from"] = source
    if lam is not None:
        document["metadata"]["design"]["rga"] = lam.tolist()
    return document
