"""Three utility boilers and two CO boilers on one 900# steam header (the fuel-economy plant).

Every boiler is the chapter-3 utility-boiler model of :mod:`simplant.boiler_header`, used
through its public ``f`` and ``h`` with its load channel held at its neutral value; this
module adds only the coupling through the header and the CO boilers' slower fuel. All of
it, with where each number comes from, is in docs/multi_boiler.md.

Per boiler ``b`` (``ub1``, ``ub2``, ``ub3``, ``co1``, ``co2``) twelve states: the printed
x1..x11 and one added state x12, the drum's storage pressure (MPa). Then one header state,
the 900# header pressure ``P_h`` (MPa). Coupling, with the printed Bernoulli line law:

- drum pressure ``p_d = x1 + x4 + x12``;
- steam-line flow into the header ``w = 30 sqrt(max(p_d^2 - P_h^2, 0))`` kg/s (the printed
  ``x2 = 30 sqrt(p_drum^2 - p_header^2)``, with a non-return valve: no reverse flow);
- drum storage ``C_d dx12/dt = x2 - w``: the printed model's steam flow x2 is the steam the
  boiler raises; what the line draws beyond it comes out of the drum's stored mass and
  energy and lowers the drum pressure (Astrom-Bell storage, :class:`DrumStorage`);
- header ``C_h dP_h/dt = sum_b w_b - L`` with ``L`` the header load (kg/s), the disturbance,
  and ``C_h = V (d rho / d p)_T`` the header's steam capacitance (:class:`HeaderCapacitance`).

At every equilibrium ``w = x2 = u1`` for each boiler and ``sum w = L``. CO boilers: the same
model with the fuel subsystem (x5, x6) ``co_fuel_time_scale`` times slower (coker off-gas),
and the firing-rate limits of :data:`CO_FIRING_LIMITS`, which the bus node enforces as the
burner's own limits. Sign conventions: a rising header load lowers the header pressure; more
firing raises drum pressure, steam flow and header pressure.

Fuel: the CO boilers burn coker off-gas, a by-product with a finite, time-varying supply
(the second disturbance, pu of one CO boiler's design fuel flow; :class:`OffGasSupply`): what
they do not burn is flared, and when their fuel demand exceeds it their dual-fuel burners
make up the difference with natural gas (the fuel dynamics are the same whichever gas feeds
them). Purchased natural gas is the utility boilers' gas plus that co-firing
(:meth:`MultiBoilerHeader.fuel_use`). At the nominal point the supply equals the CO boilers'
use: nothing flared, nothing co-fired.

Outputs: header pressure (MPa); per boiler drum level (m), steam temperature (degC) and
steam-line flow ``w`` (kg/s); per utility boiler the natural-gas flow ``x5 / FUEL_GAIN`` in
per unit of the design fuel flow (1 = the steady fuel flow at firing rate 1), so its time
integral is the gas used in design-fuel-flow seconds; the off-gas surplus (available minus
the CO boilers' fuel, pu: above 0 flared, below 0 co-fired gas); the CO1 - CO2 steam split
(kg/s); per boiler the drum pressure ``p_d`` (MPa).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy.optimize import root

from simplant.boiler_header import KPPH_TO_KG_S, BoilerHeader
from simplant.model import ContinuousModel, OperatingPoint, Signal

UTILITY_BOILERS = ("ub1", "ub2", "ub3")
CO_BOILERS = ("co1", "co2")
BOILERS = UTILITY_BOILERS + CO_BOILERS
BOILER_STATES = 12  # printed x1..x11 and the drum storage pressure x12
BOILER_INPUTS = ("feedwater_flow", "firing_rate", "spray_flow")
# The printed fuel model's steady gain x5 / u2 (the thesis prints it as "about 6.95 u2").
FUEL_GAIN = (0.1731 * 0.1758 - 0.0177) / 0.001833
LINE_COEFFICIENT = 30.0  # printed: x2 = 30 sqrt(p_drum^2 - p_header^2), kg/s per MPa
_FUEL_ROWS = slice(4, 6)  # x5, x6 in a boiler's printed state vector
_STATE_UNITS = (
    "MPa", "kg/s", "kg/s^2", "MPa", "1", "1/s", "kg/m^3", "degC", "degC/s", "degC/s^2", "degC/s^3", "MPa",
)


@dataclass(frozen=True)
class FiringLimits:
    """A burner's firing-rate range (normalized) and slew rate (per second)."""

    minimum: float
    maximum: float
    rate_per_s: float

    def apply(self, previous: float, command: float, dt: float) -> float:
        """The firing rate ``dt`` seconds after ``previous`` while commanded to ``command``."""
        step = self.rate_per_s * dt
        change = command - previous
        # Exactly the command once it is within reach (no round-off left between the two).
        moved = command if abs(change) <= step else previous + (step if change > 0 else -step)
        return min(max(moved, self.minimum), self.maximum)


# The CO boilers' burners fire 0.25..1 and move at most 0.16 per minute.
CO_FIRING_LIMITS = FiringLimits(minimum=0.25, maximum=1.0, rate_per_s=0.16 / 60.0)


@dataclass(frozen=True)
class OffGasSupply:
    """The coker off-gas the cokers send to the CO boilers over plant time: a by-product, so
    what is not burned is flared and a shortfall is made up by co-firing natural gas.

    ``points``: ``(t_s, pu)`` pairs, plant time in s strictly increasing, availability in pu
    of one CO boiler's design fuel flow (both boilers together; the nominal point burns
    0.661), linear between points and constant beyond the ends. Empty: the nominal point's
    use at all times (neither flared nor short).
    """

    points: tuple[tuple[float, float], ...] = ()

    def __post_init__(self):
        if len(self.points) > OFFGAS_POINTS_MAX:
            raise ValueError(f"offgas.points: at most {OFFGAS_POINTS_MAX} points, got {len(self.points)}")
        for k, point in enumerate(self.points):
            if len(point) != 2 or not all(isinstance(v, (int, float)) and np.isfinite(v) for v in point):
                raise ValueError(f"offgas.points[{k}]: expected (t_s, pu), two finite numbers, got {point!r}")
            if point[1] < 0:
                raise ValueError(f"offgas.points[{k}]: availability must be >= 0 pu, got {point[1]}")
            if k and not point[0] > self.points[k - 1][0]:
                raise ValueError(f"offgas.points[{k}]: times must increase strictly, got {point[0]} after "
                                 f"{self.points[k - 1][0]}")

    def available(self, t: float, nominal: float) -> float:
        """Off-gas available at plant time ``t`` s, pu; ``nominal`` when no profile is declared."""
        if not self.points:
            return nominal
        times = [p[0] for p in self.points]
        return float(np.interp(t, times, [p[1] for p in self.points]))


@dataclass(frozen=True)
class DrumStorage:
    """Astrom-Bell (2000) global mass and energy balance of a drum boiler, reduced to one
    number: the steam mass per MPa the drum gives up when more steam leaves than is raised.

    Steam-table data at 7.0186 MPa and the volumes are the seed digest's (section 3b, the
    Astrom-Bell boiler, of the same class as these: about 58 kg/s); metal mass and specific
    heat are the paper's. Units: kg, m^3, kJ, MPa, K. Eliminating the water-volume derivative
    from ``e11 V' + e12 p' = q_f - q_s`` and ``e21 V' + e22 p' = Q + q_f h_f - q_s h_s`` gives
    ``p' = -q_s (h_s - e21/e11) / (e22 - e12 e21/e11)`` at fixed heat and feedwater.
    """

    rho_w: float = 739.9
    rho_s: float = 36.6
    h_w: float = 1267.8
    h_s: float = 2772.3
    dh_w_dp: float = 51.9
    dh_s_dp: float = -13.3
    drho_w_dp: float = -18.1
    drho_s_dp: float = 5.9
    dt_s_dp: float = 11.53
    water_volume: float = 57.5
    total_volume: float = 85.0
    metal_mass: float = 300_000.0
    metal_cp: float = 0.55

    @property
    def capacitance_kg_per_mpa(self) -> float:
        steam_volume = self.total_volume - self.water_volume
        e11 = self.rho_w - self.rho_s
        e12 = steam_volume * self.drho_s_dp + self.water_volume * self.drho_w_dp
        e21 = self.rho_w * self.h_w - self.rho_s * self.h_s
        e22 = (
            steam_volume * (self.h_s * self.drho_s_dp + self.rho_s * self.dh_s_dp)
            + self.water_volume * (self.h_w * self.drho_w_dp + self.rho_w * self.dh_w_dp)
            - 1000.0 * self.total_volume  # p V_t: MPa m^3 = 1000 kJ
            + self.metal_mass * self.metal_cp * self.dt_s_dp
        )
        return (e22 - e12 * e21 / e11) / (self.h_s - e21 / e11)


@dataclass(frozen=True)
class HeaderCapacitance:
    """Steam mass per MPa held by the header and the boiler steam leads.

    ``volume_m3``: a 300 m run of 24-inch schedule-80 pipe (0.548 m bore, 71 m^3) and five
    50 m, 16-inch schedule-80 leads (0.364 m bore, 26 m^3), rounded to 100 m^3.
    ``density_slope``: (d rho / d p) at constant temperature for steam at 6.306 MPa, 500 degC
    (IAPWS-IF97: rho = 18.59 kg/m^3, slope 3.108 kg/m^3 per MPa); isothermal because the
    transients of interest last minutes against the steam-to-wall heat exchange and the
    attemperators hold the temperature.
    """

    volume_m3: float = 100.0
    density_slope: float = 3.108  # kg/m^3 per MPa

    @property
    def capacitance_kg_per_mpa(self) -> float:
        return self.volume_m3 * self.density_slope


def _signals() -> tuple[tuple[Signal, ...], tuple[Signal, ...], tuple[Signal, ...]]:
    states = tuple(
        Signal(f"{b}_x{k + 1}", _STATE_UNITS[k], f"{b} state x{k + 1}")
        for b in BOILERS for k in range(BOILER_STATES)
    ) + (Signal("header_pressure", "MPa", "900# header pressure"),)
    inputs = tuple(
        s
        for b in BOILERS
        for s in (
            Signal(f"{b}_feedwater_flow", "kg/s", f"{b} feedwater"),
            Signal(f"{b}_firing_rate", "1", f"{b} normalized firing demand"),
            Signal(f"{b}_spray_flow", "kg/s", f"{b} attemperator spray"),
        )
    )
    outputs = (Signal("header_pressure", "MPa", "900# header pressure"),) + tuple(
        s
        for b in BOILERS
        for s in (
            Signal(f"{b}_drum_level", "m", f"{b} drum level (printed deviation form)"),
            Signal(f"{b}_steam_temperature", "degC", f"{b} superheated steam temperature"),
            Signal(f"{b}_steam_flow", "kg/s", f"{b} steam-line flow into the header"),
        )
    ) + tuple(Signal(f"{b}_gas_flow", "pu", f"{b} natural-gas flow, 1 = design fuel flow") for b in UTILITY_BOILERS) + (
        Signal("offgas_surplus", "pu", "off-gas available minus the CO boilers' fuel flow: > 0 flared, < 0 co-fired gas"),
        Signal("co_steam_split", "kg/s", "CO1 minus CO2 steam-line flow"),
    ) + tuple(Signal(f"{b}_drum_pressure", "MPa", f"{b} drum pressure (x1 + x4 + x12)") for b in BOILERS)
    return states, inputs, outputs


STATES, INPUTS, OUTPUTS = _signals()
DISTURBANCES = (
    Signal("header_load", "kg/s", "steam draw of the 900# header"),
    Signal("offgas_available", "pu", "coker off-gas the cokers send to the CO boilers, 1 = one boiler's design fuel flow"),
)
FUEL_USE = ("ub_natural_gas", "co_natural_gas", "offgas_burned", "offgas_flared")  # pu, :meth:`MultiBoilerHeader.fuel_use`
OFFGAS_POINTS_MAX = 10_000
OUTPUT_NAMES = tuple(s.name for s in OUTPUTS)
INPUT_NAMES = tuple(s.name for s in INPUTS)
HEADER_STATE = len(STATES) - 1


def boiler_slice(boiler: str) -> slice:
    """The states of ``boiler`` in the plant's state vector."""
    i = BOILERS.index(boiler)
    return slice(BOILER_STATES * i, BOILER_STATES * (i + 1))


def input_index(boiler: str, name: str) -> int:
    """Index of ``boiler``'s input ``name`` (one of :data:`BOILER_INPUTS`)."""
    return len(BOILER_INPUTS) * BOILERS.index(boiler) + BOILER_INPUTS.index(name)


@dataclass(frozen=True)
class MultiBoilerHeader(ContinuousModel):
    """Three utility boilers (``utility``, the single-boiler model) and two CO boilers on one
    header. Construction is cheap; the nominal operating point is solved on first use.

    The nominal point puts each utility boiler at the single boiler's documented point
    (firing 0.4, level 1 m, steam 500 degC, header 6.306 MPa) and each CO boiler at
    ``co_steam_flow_kpph`` with the same level and temperature; the header load is what
    they send together.
    """

    utility: BoilerHeader = field(default_factory=BoilerHeader)
    header: HeaderCapacitance = HeaderCapacitance()
    storage: DrumStorage = DrumStorage()
    co_fuel_time_scale: float = 3.0
    co_steam_flow_kpph: float = 375.0  # each; 750 kpph for the pair

    name = "multi_boiler"
    states = STATES
    inputs = INPUTS
    disturbances = DISTURBANCES
    outputs = OUTPUTS

    def __post_init__(self):
        for name in ("co_fuel_time_scale", "co_steam_flow_kpph"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.header.capacitance_kg_per_mpa > 0:
            raise ValueError("header capacitance must be > 0 (volume and density slope)")
        if not self.storage.capacitance_kg_per_mpa > 0:
            raise ValueError("drum storage capacitance must be > 0")

    # --- the model -----------------------------------------------------------------------

    def f(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        c = self._constants
        ph = float(x[HEADER_STATE])
        dx = np.empty(len(STATES))
        inflow = 0.0
        for i, boiler in enumerate(BOILERS):
            xb = x[BOILER_STATES * i : BOILER_STATES * (i + 1)]
            w = _line_flow(xb, ph)
            row = BOILER_STATES * i
            printed = self.utility.f(xb[:11], u[3 * i : 3 * i + 3], c.neutral_load)
            if i >= len(UTILITY_BOILERS):
                printed[_FUEL_ROWS] /= self.co_fuel_time_scale
            dx[row : row + 11] = printed
            dx[row + 11] = (float(xb[1]) - w) / c.storage
            inflow += w
        dx[HEADER_STATE] = (inflow - float(d[0])) / c.header
        return dx

    def h(self, x: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        neutral = self._constants.neutral_load
        ph = float(x[HEADER_STATE])
        y = np.empty(len(OUTPUTS))
        y[0] = ph
        for i in range(len(BOILERS)):
            xb = x[BOILER_STATES * i : BOILER_STATES * (i + 1)]
            printed = self.utility.h(xb[:11], u[3 * i : 3 * i + 3], neutral)
            y[1 + 3 * i] = printed[0]
            y[2 + 3 * i] = printed[2]
            y[3 + 3 * i] = _line_flow(xb, ph)
        k = 1 + 3 * len(BOILERS)
        y[k : k + len(UTILITY_BOILERS)] = self.gas_flows(x)
        k += len(UTILITY_BOILERS)
        y[k] = float(d[1]) - float(self.co_fuel_flows(x).sum())
        y[k + 1] = y[3 + 3 * BOILERS.index("co1")] - y[3 + 3 * BOILERS.index("co2")]
        y[k + 2 :] = [_drum_pressure(x[BOILER_STATES * i : BOILER_STATES * (i + 1)]) for i in range(len(BOILERS))]
        return y

    def gas_flows(self, x: np.ndarray) -> np.ndarray:
        """Natural-gas flow of each utility boiler, per unit of the design fuel flow."""
        return np.array([x[BOILER_STATES * i + 4] for i in range(len(UTILITY_BOILERS))]) / FUEL_GAIN

    def co_fuel_flows(self, x: np.ndarray) -> np.ndarray:
        """Fuel flow of each CO boiler (off-gas and co-fired gas together), pu of design fuel flow."""
        n = len(UTILITY_BOILERS)
        return np.array([x[BOILER_STATES * (n + j) + 4] for j in range(len(CO_BOILERS))]) / FUEL_GAIN

    def fuel_use(self, x: np.ndarray, available: float) -> np.ndarray:
        """Fuel flows now, pu, in the order of :data:`FUEL_USE`: the utility boilers' natural
        gas, the CO boilers' co-fired natural gas (their fuel beyond the off-gas available),
        the off-gas burned (at most ``available``) and the off-gas flared (the rest of it).
        Purchased natural gas is the first two; total fuel energy the first three."""
        co = float(self.co_fuel_flows(x).sum())
        burned = min(co, available)
        return np.array((float(self.gas_flows(x).sum()), co - burned, burned, available - burned))

    def operating_point(self) -> OperatingPoint:
        return self._nominal

    def equilibrium(self, header_load_kg_s: float, co_steam_flow_kpph: tuple[float, float] | None = None) -> OperatingPoint:
        """The steady state at header load ``header_load_kg_s`` with the header at 6.306 MPa,
        every level at 1 m and every steam temperature at 500 degC, the CO boilers at
        ``co_steam_flow_kpph`` (default nominal) and the utility boilers sharing the rest
        at equal firing rates (what the PI master's equal participation settles to)."""
        if not np.isfinite(header_load_kg_s) or header_load_kg_s <= 0:
            raise ValueError(f"header_load_kg_s must be > 0, got {header_load_kg_s}")
        flows = self._co_flows(co_steam_flow_kpph)
        return _solve(self, flows, load=float(header_load_kg_s), guess=self._nominal)

    # --- derived constants -----------------------------------------------------------------

    @cached_property
    def _constants(self) -> "_Constants":
        return _Constants(
            neutral_load=np.array((self.utility.calibration.nominal_load,)),
            storage=self.storage.capacitance_kg_per_mpa,
            header=self.header.capacitance_kg_per_mpa,
        )

    @cached_property
    def _nominal(self) -> OperatingPoint:
        return _solve(self, self._co_flows(None), load=None, guess=None)

    def _co_flows(self, kpph: tuple[float, float] | None) -> tuple[float, ...]:
        kpph = (self.co_steam_flow_kpph,) * len(CO_BOILERS) if kpph is None else tuple(kpph)
        if len(kpph) != len(CO_BOILERS) or not all(np.isfinite(v) and v > 0 for v in kpph):
            raise ValueError(f"co_steam_flow_kpph must be {len(CO_BOILERS)} flows > 0 kpph, got {kpph}")
        return tuple(v * KPPH_TO_KG_S for v in kpph)


@dataclass(frozen=True)
class _Constants:
    neutral_load: np.ndarray  # the single boiler's nominal load: its load channel adds nothing
    storage: float  # C_d, kg/MPa
    header: float  # C_h, kg/MPa


def _drum_pressure(xb: np.ndarray) -> float:
    """The printed drum pressure x1 + x4 with the added storage pressure x12, MPa."""
    return float(xb[0] + xb[3] + xb[11])


def _line_flow(xb: np.ndarray, ph: float) -> float:
    pd = _drum_pressure(xb)
    # Non-return valve on each steam lead: no flow back from the header into a drum.
    return LINE_COEFFICIENT * float(np.sqrt(max(pd * pd - ph * ph, 0.0)))


def _solve(
    model: MultiBoilerHeader, co_flows: tuple[float, ...], load: float | None, guess: OperatingPoint | None
) -> OperatingPoint:
    """Root-find the plant's 61 states, every input but the utility boilers' firing rate and
    one more unknown: the header load (``load`` None, utility firing at the single boiler's
    nominal) or the utility boilers' common firing rate (``load`` given).

    Equations: f = 0 (61), the header at its target, each level and steam temperature at its
    target, each CO boiler's line flow at its setpoint: 74 equations in 74 unknowns.
    """
    ub = model.utility
    n, nb = len(STATES), len(BOILERS)
    fixed_firing = ub.firing_rate_nominal
    co_rows = range(len(UTILITY_BOILERS), nb)

    def unpack(z: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        x = z[:n]
        u = np.empty(3 * nb)
        u[0::3] = z[n : n + nb]  # feedwater
        u[2::3] = z[n + nb : n + 2 * nb]  # spray
        extra = float(z[-1])
        u[1::3] = fixed_firing if load is None else extra
        u[[3 * i + 1 for i in co_rows]] = z[n + 2 * nb : n + 2 * nb + len(co_rows)]
        return x, u, (extra if load is None else load)

    def disturbance(x: np.ndarray, ld: float) -> np.ndarray:
        # The off-gas available is what the CO boilers burn here: neither flared nor short.
        return np.array((ld, float(model.co_fuel_flows(x).sum())))

    def residual(z: np.ndarray) -> np.ndarray:
        x, u, ld = unpack(z)
        d = disturbance(x, ld)
        y = model.h(x, u, d)
        levels = y[1 : 1 + 3 * nb : 3] - ub.level_target_m
        temps = y[2 : 2 + 3 * nb : 3] - ub.steam_temp_target_c
        flows = y[[3 + 3 * i for i in co_rows]] - np.array(co_flows)
        header = (y[0] - ub.header_target_mpa,)
        return np.concatenate((model.f(x, u, d), header, levels, temps, flows))

    sol = root(residual, _initial_guess(model, guess, load), method="hybr", options={"xtol": 1e-14})
    res = float(np.max(np.abs(residual(sol.x))))
    if not sol.success or res > 1e-9:
        raise RuntimeError(f"multi_boiler operating point not found: {sol.message} (residual {res:g})")
    x, u, ld = unpack(sol.x)
    d = disturbance(x, ld)
    return OperatingPoint(
        x=tuple(x.tolist()), u=tuple(u.tolist()), d=tuple(d.tolist()),
        y=tuple(model.h(x, u, d).tolist()),
        residual=float(np.max(np.abs(model.f(x, u, d)))),
    )


def _initial_guess(model: MultiBoilerHeader, point: OperatingPoint | None, load: float | None) -> np.ndarray:
    nb = len(BOILERS)
    if point is None:
        # Every boiler at the single boiler's point, storage at zero, header at target.
        op = model.utility.operating_point()
        x = np.concatenate([np.append(op.x, 0.0)] * nb + [[model.utility.header_target_mpa]])
        u = np.array(op.u * nb)
        extra = nb * op.x[1]
    else:
        x, u = np.array(point.x), np.array(point.u)
        extra = point.d[0]
    co_firing = [u[3 * i + 1] for i in range(len(UTILITY_BOILERS), nb)]
    if load is not None:
        extra = u[1]  # the utility firing rate becomes the unknown
    return np.concatenate((x, u[0::3], u[2::3], co_firing, [extra]))
