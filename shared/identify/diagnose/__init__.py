"""Model-discrepancy diagnosis: where the nominal model misses a run, and which effect it lacks.

``pendulab diagnose RUN --rig R --params P`` (``docs/diagnose.md``):

1. **Simulate** the nominal model with the run's recorded inputs from the run's
   initial state (positions from the first samples, speeds from a Savitzky-Golay
   derivative); residual = measured - simulated, per measured channel; fit % =
   ``100 (1 - NRMSE)`` with ``NRMSE = |y - y_sim| / |y - mean(y)|`` (MATLAB's
   ``compare``). The zero of the angle gravity acts on (an encoder's zero is never
   exactly the hanging position, and a counter sits half a count below the shaft on
   average) is fitted with it, as a nuisance parameter.
2. **Localise**: the run is cut into back-to-back windows, each simulated from the
   measured state at its start (so an unstable or chaotic model cannot run away); the
   half-second stretches holding most of this windowed residual are the time windows.
   The operating conditions (near-zero speed, direction reversals, input off, small
   and large inputs, after input steps, large accelerations, high speed) are judged
   on the equation error (measured minus modelled acceleration at the measured state),
   which, unlike a simulated output, does not accumulate: a condition holding a larger
   share of it than of the time is where the model's forces are wrong.
3. **Name the effect**: every (effect, location) of :mod:`pendulab.sensing.augmented` that is
   meaningful on the rig is fitted on the first part of the run (windowed output
   error, bounded least squares from the best of a coarse grid and of the rig's own
   identification's answer, the gravity angle's zero and the nominal parameters the
   effect trades off against refitted with it), scored by BIC
   (``N ln(RSS/N) + k ln N``) and AIC, and confirmed on the held-out rest of the run
   (against the nominal model, and against it with only the moved parameters
   refitted). The answer is ``none`` unless a candidate lowers the BIC by
   :attr:`Settings.evidence` and removes, on the held-out part, both a fraction
   :attr:`Settings.min_heldout_gain` of the nominal residual energy and more than the
   sensors' noise energy (and, with moved parameters, the same evidence and fraction
   against the model with only those moved); of those that do, the lowest BIC wins.
4. **Augment**: the winner is added to the parameter set and written as a parameter
   file with an ``[[augment]]`` table (:func:`pendulab.sensing.augmented.write_model`).
5. **Show the gap shrink**: fit % per channel before and after, plots of measured vs
   nominal vs augmented and of the residuals, the JSON result and an HTML report.

Modules: ``data`` (settings, data preparation, simulation against a run),
``localisation`` (where the nominal model disagrees), ``candidates`` (candidate
fitting), ``starts`` (first guesses from the rigs' identification methods),
``result`` (:class:`Diagnosis`, :func:`diagnose`), ``iterate`` (``--iterate``:
:func:`diagnose_iteratively`, passes until ``none``, the joint refit and re-checks),
``report`` (summary, augmented file, figures, HTML report, also of the passes),
``excite`` (:func:`excitation`). Every name
is re-exported here.
"""

from __future__ import annotations

from pendulab.identify.diagnose.candidates import (
    Candidate,
    _Coding,
    _information,
    fit_candidate,
    fit_moved,
    moved_json,
)
from pendulab.identify.diagnose.data import (
    DEFAULT_WINDOW,
    GRAVITY_CHANNEL,
    MAX_ZERO,
    SMOOTHING_SPAN,
    ZERO_UNIT,
    Prepared,
    Settings,
    _savgol,
    _smoothing_span,
    _windows,
    _zeroed,
    fit_percent,
    fit_zero,
    potentiometer_path,
    prepare,
    residuals,
    simulate_free,
    simulate_windows,
)
from pendulab.identify.diagnose.excite import LEAD_IN, STRATA, excitation
from pendulab.identify.diagnose.iterate import (
    DEFAULT_MAX_PASSES,
    Iteration,
    Recheck,
    diagnose_iteratively,
    recheck,
    refit_jointly,
)
from pendulab.identify.diagnose.localisation import (
    CONDITION_HINTS,
    Condition,
    _expand,
    condition_masks,
    describe_localisation,
    equation_error,
    localise,
)
from pendulab.identify.diagnose.report import (
    _figures,
    iteration_summary,
    moved_lines,
    summary_text,
    write_augmented,
    write_iteration_augmented,
    write_iteration_report,
    write_report,
)
from pendulab.identify.diagnose.result import Diagnosis, _by_channel, diagnose, jsonable, nrmse
from pendulab.identify.diagnose.starts import (
    coulomb_from_decrement,
    pendulum_inertia_from_swing,
    physics_starts,
    swing_frequency,
)

# The private names too: everything the single module held is still reachable here.
__all__ = [
    "CONDITION_HINTS",
    "DEFAULT_MAX_PASSES",
    "DEFAULT_WINDOW",
    "GRAVITY_CHANNEL",
    "LEAD_IN",
    "MAX_ZERO",
    "SMOOTHING_SPAN",
    "STRATA",
    "ZERO_UNIT",
    "Candidate",
    "Condition",
    "Diagnosis",
    "Iteration",
    "Prepared",
    "Recheck",
    "Settings",
    "_Coding",
    "_by_channel",
    "_expand",
    "_figures",
    "_information",
    "_savgol",
    "_smoothing_span",
    "_windows",
    "_zeroed",
    "condition_masks",
    "coulomb_from_decrement",
    "describe_localisation",
    "diagnose",
    "diagnose_iteratively",
    "equation_error",
    "excitation",
    "fit_candidate",
    "fit_moved",
    "fit_percent",
    "fit_zero",
    "iteration_summary",
    "jsonable",
    "localise",
    "moved_json",
    "moved_lines",
    "nrmse",
    "pendulum_inertia_from_swing",
    "physics_starts",
    "potentiometer_path",
    "prepare",
    "recheck",
    "refit_jointly",
    "residuals",
    "simulate_free",
    "simulate_windows",
    "summary_text",
    "swing_frequency",
    "write_augmented",
    "write_iteration_augmented",
    "write_iteration_report",
    "write_report",
]
