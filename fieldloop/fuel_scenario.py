"""The fuel-economy scenarios: header-load moves and the coker off-gas supply over plant time.

Two scenarios, each run with every strategy of :mod:`fieldloop.fuel_strategies`:

- ``day``: a plant day, its events (five header-load moves, a coker drum switch that cuts the
  off-gas below what the two CO burners need at their minimum firing, a slow rise and fall
  of off-gas production) at the clock hours of :data:`DAY_LOAD_MOVES` and
  :data:`DAY_OFFGAS`, compressed into ``hours`` of plant time (default 4: the event *times*
  scale by ``hours / 24``; ramps keep their real duration in minutes, because the plant's
  dynamics are not scaled, except where that would overrun half the way to the next event). Accounted from plant time 0.
- ``thesis``: the thesis's own case, one 100 kpph header-load increase at minute 2, with the
  off-gas supply constant at what the CO boilers need to carry the step on top of their
  nominal 375 kpph each (so the baseline flares it and a strategy that takes the step with
  the CO boilers burns it). Accounted from the step, as the thesis does.

Units: times s (clock hours and ramp minutes where the names say so), load moves kpph,
off-gas pu of one CO boiler's design fuel flow (both boilers together; the nominal point
burns 0.661).
"""

from __future__ import annotations

from dataclasses import dataclass

from simplant.boiler_header import KPPH_TO_KG_S
from simplant.multi_boiler import CO_BOILERS, MultiBoilerHeader, OffGasSupply, input_index
from simplant.node import LoadStep, Scenario

DAY_HOURS = 4.0  # plant hours the 24 clock hours are compressed into (module docstring)
# (clock hour, kpph): night low, morning rise, noon, evening fall, late evening.
DAY_LOAD_MOVES = ((2.0, -100.0), (6.5, 200.0), (11.0, 100.0), (17.0, -150.0), (21.0, -50.0))
# (clock hour, ramp minutes, pu): off-gas production; the drum switch at 09:00 drops it to
# 0.42 pu in one minute (below 2 x 0.25, the burners' floor) and it recovers over ten.
DAY_OFFGAS_START_PU = 0.78
DAY_OFFGAS = ((9.0, 1.0, 0.42), (11.0, 10.0, 0.75), (15.0, 60.0, 0.85), (20.0, 30.0, 0.78))
THESIS_STEP_KPPH = 100.0
THESIS_STEP_MINUTE = 2.0


@dataclass(frozen=True)
class FuelScenario:
    """One scenario: its name, length (plant s), header-load moves, off-gas supply, the plant
    time its fuel accounting starts at (s) and a one-line description."""

    name: str
    duration_s: float
    load: Scenario
    offgas: OffGasSupply
    window_start_s: float
    description: str

    def __post_init__(self):
        if not self.duration_s > self.window_start_s >= 0:
            raise ValueError(f"{self.name}: duration_s must exceed window_start_s >= 0, got "
                             f"{self.duration_s} and {self.window_start_s}")


def day_scenario(hours: float = DAY_HOURS) -> FuelScenario:
    """The plant day compressed into ``hours`` of plant time (module docstring)."""
    if not 0 < hours <= 24:
        raise ValueError(f"hours: the day is compressed into 0 < hours <= 24 plant hours, got {hours}")
    at = hours / 24.0 * 3600.0  # plant s per clock hour
    points = [(0.0, DAY_OFFGAS_START_PU)]
    starts = [clock * at for clock, _, _ in DAY_OFFGAS] + [hours * 3600.0]
    for k, (_, ramp_min, pu) in enumerate(DAY_OFFGAS):
        # A ramp is cut short only where the compression leaves it less room than that.
        end = min(starts[k] + 60.0 * ramp_min, 0.5 * (starts[k] + starts[k + 1]))
        points += [(starts[k], points[-1][1]), (end, pu)]
    return FuelScenario(
        name="day", duration_s=hours * 3600.0,
        load=Scenario(tuple(LoadStep(clock * at, kpph) for clock, kpph in DAY_LOAD_MOVES)),
        offgas=OffGasSupply(tuple(points)), window_start_s=0.0,
        description=(f"a plant day in {hours:g} h of plant time (event times x {hours / 24:g}, ramps real): "
                     f"five header-load moves, a coker drum switch cutting the off-gas to 0.42 pu"),
    )


def thesis_scenario(minutes: float = 60.0, model: MultiBoilerHeader | None = None) -> FuelScenario:
    """The thesis's case over ``minutes`` (module docstring)."""
    step_s = 60.0 * THESIS_STEP_MINUTE
    if not 60.0 * minutes > step_s:
        raise ValueError(f"minutes must exceed the step at minute {THESIS_STEP_MINUTE:g}, got {minutes}")
    model = model or MultiBoilerHeader()
    point = model.operating_point()
    each = model.co_steam_flow_kpph + THESIS_STEP_KPPH / len(CO_BOILERS)
    carried = model.equilibrium(point.d[0] + THESIS_STEP_KPPH * KPPH_TO_KG_S, (each, each))
    # At equilibrium the fuel flow (pu) is the firing rate: the off-gas that carries the step.
    available = sum(carried.u[input_index(b, "firing_rate")] for b in CO_BOILERS)
    return FuelScenario(
        name="thesis", duration_s=60.0 * minutes,
        load=Scenario((LoadStep(step_s, THESIS_STEP_KPPH),)),
        offgas=OffGasSupply(((0.0, available),)), window_start_s=step_s,
        description=(f"the thesis's case: +{THESIS_STEP_KPPH:g} kpph at minute {THESIS_STEP_MINUTE:g}, "
                     f"{minutes:g} min, off-gas constant at {available:.4f} pu (the CO boilers' fuel "
                     f"with the step on them)"),
    )
