"""Replay recorded experiments through a model, measure its error, and fit it.

`replay` runs every experiment of a `cosim.experiments.DataSet` through its system and
reports, per experiment and measured signal, the RMS, largest and final error, beside a
trivial baseline: the commanded equilibrium through a first-order lag whose time
constant is fitted to the same data (the best such lag, so a model that loses to it is
plainly wrong). `calibrate` fits named parameters (of the system, or of a sensor, named
``sensor.<signal>.<field>``) by `scipy.optimize.least_squares` on the replay residuals
of every measured signal, each weighted by its noise as estimated from the data
(`cosim.experiments.noise_level`), with bounds from the parameters' declared ranges and
95 % confidence intervals from the Jacobian, ``(JᵀJ)⁻¹ s²``.
"""

from cosim.calibration.fitting import Calibration, calibrate, split_holdout, write_override_file
from cosim.calibration.least_squares import CORRELATION_FLAG, Fit, fit_least_squares
from cosim.calibration.replay import (
    Replay,
    check_inputs,
    check_measured,
    fit_baseline,
    input_range,
    lag_response,
    replay,
    run_pool,
    simulate_experiment,
)
from cosim.models import load_override_file
from cosim.models.files import is_override_file

__all__ = [
    "Fit",
    "fit_least_squares",
    "lag_response",
    "Replay",
    "replay",
    "calibrate",
    "Calibration",
    "write_override_file",
    "load_override_file",
    "is_override_file",
    "simulate_experiment",
    "input_range",
    "check_inputs",
    "check_measured",
    "fit_baseline",
    "split_holdout",
    "CORRELATION_FLAG",
    "run_pool",
]
