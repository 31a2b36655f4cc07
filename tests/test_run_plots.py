"""The run plot explains itself: every axis names its quantity and DBC unit, setpoints appear
only where a controller regulates the signal, actuator panels show their limits, events and
modes are marked with a legend, and a HIL title follows the deployments."""

import matplotlib.pyplot as plt
import pytest

from fieldloop.boiler import HilConfig, run_hil
from fieldloop.drill_file import load_drill
from fieldloop.drills import report, run_drill
from fieldloop.hil import BusConfig
from fieldloop.report_model import TimelineEvent
from fieldloop.run_plots import figure
from fieldloop.run_report import drill_plot, hil_plot
from fieldloop.run_traces import run_title
from protocol.coefficients import load_coefficients
from tests.conftest import REPO

UNITS = {"DrumLevel": "m", "HeaderPressure": "MPa", "SteamTemp": "degC", "HeaderLoad": "kpph",
         "FeedwaterFlow": "kg/s", "FiringRate": "1", "SprayFlow": "kg/s"}


@pytest.fixture(scope="module")
def drill_figure(db):
    run = run_drill(load_drill(REPO / "drills" / "level_sensor_fail.toml"), db)
    fig = figure(drill_plot(run, report(run)))
    yield fig
    plt.close(fig)


@pytest.fixture(scope="module")
def hil_figure(db):
    coeffs = load_coefficients(REPO / "examples" / "boiler_pi.json", db=db)
    rep, log = run_hil(coeffs, db, BusConfig("virtual", "plots-hil"), HilConfig(minutes=12.0, load_step_minute=2.0))
    fig = figure(hil_plot(rep, log, db, coeffs, "boiler", "boiler_pi.json"))
    yield fig
    plt.close(fig)


def _signal_axes(fig):
    return [ax for ax in fig.axes if ax.get_ylabel() != "loop mode"]


@pytest.mark.parametrize("which", ["drill_figure", "hil_figure"])
def test_every_signal_axis_names_its_dbc_unit(request, which):
    fig = request.getfixturevalue(which)
    labels = sorted(ax.get_ylabel() for ax in _signal_axes(fig))
    assert labels == sorted(f"{name}, {unit}" for name, unit in UNITS.items())


@pytest.mark.parametrize("which", ["drill_figure", "hil_figure"])
def test_every_axis_has_plant_time_in_minutes(request, which):
    assert {ax.get_xlabel() for ax in request.getfixturevalue(which).axes} == {"plant time, min"}


def test_a_setpoint_is_drawn_only_for_regulated_signals(hil_figure):
    by_label = {ax.get_ylabel(): ax for ax in hil_figure.axes}
    for name in ("DrumLevel", "HeaderPressure", "SteamTemp"):
        assert "setpoint" in [t.get_text() for t in by_label[f"{name}, {UNITS[name]}"].get_legend().get_texts()]
    assert "setpoint" not in [t.get_text() for t in by_label["HeaderLoad, kpph"].get_legend().get_texts()]


def test_actuator_panels_show_the_controller_limits(hil_figure):
    by_label = {ax.get_ylabel(): ax for ax in hil_figure.axes}
    texts = [t.get_text() for t in by_label["FiringRate, 1"].get_legend().get_texts()]
    assert "limits [0.05, 1]" in texts


def test_injected_and_detected_faults_are_in_the_event_legend(drill_figure):
    (legend,) = drill_figure.legends
    assert {"fault injected", "fault detected"} <= {t.get_text() for t in legend.get_texts()}


def test_the_mode_panel_names_every_loop_and_the_modes_it_shows(drill_figure):
    (modes,) = [ax for ax in drill_figure.axes if ax.get_ylabel() == "loop mode"]
    assert [t.get_text() for t in modes.get_yticklabels()] == ["FeedwaterFlow", "FiringRate", "SprayFlow"]
    assert {t.get_text() for t in modes.get_legend().get_texts()} == {"AUTO", "FALLBACK"}


def test_no_panel_is_left_empty(drill_figure, hil_figure):
    for fig in (drill_figure, hil_figure):
        assert all(ax.has_data() for ax in fig.axes)


def test_a_hil_title_follows_deployments_and_switches():
    events = [TimelineEvent(0.0, "start", None, "outputs from feedback"),
              TimelineEvent(720.0, "deploy", None, "pid_v2 installed and active")]
    title = run_title("hil", "boiler", events, "boiler_pi.json")
    assert title.startswith("fieldloop hil: boiler, boiler_pi.json") and "pid_v2 installed and active at 12.0 min" in title
