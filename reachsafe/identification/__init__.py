"""From measured data to a better model, for any grey-box model: what the model gets wrong, which named effect
causes it, the extended model, and the gain.

Modules: ``logs`` (reading and validating logs), ``cfusd`` (Crazyflie micro-SD binary files),
``expressions`` (column expressions and row conditions), ``quality`` (noise and glitches before any fit),
``greybox`` (models and their effect catalogs), ``identify`` (output-error fits), ``lsq`` (the least-squares
solver), ``selector`` (``EffectSelector``: a log in, the report out), ``selection`` (the search over effects,
bootstrap), ``settings`` (its rules), ``curves`` (an effect's curve over the range flown), ``statistics``
(correlations, intervals), ``rotors`` (the lag from the command to logged rotor speeds), ``evaluation``
(held-out prediction, carry-over, the certificate, whiteness), ``report`` (the report's schema and sentence)
and ``dynamics`` (the extended model as level-set dynamics, ``to_dynamics``). A package offers a grey-box model to
``reachsafe identify --model NAME`` as a ``reachsafe.plugins.ModelEntry`` in the ``reachsafe.models``
entry-point group.

Remaining structure is reported as ``unexplained`` when the lag-1 autocorrelation of the normalised output
residuals exceeds ``whiteness_limit`` (white measurement noise gives about 0; a smooth unmodelled drift gives
nearly 1), when their power exceeds ``residual_limit`` times the noise power, when either cannot be
computed, or when an effect the evidence asked for was rejected as physically implausible (``rejected``: its
fitted coefficients are outside the range its physics allows or at a bound of the search). Glitch rows
(``quality``) are excluded from fits and evaluation and listed in the report.
"""

from reachsafe.identification.evaluation import PREFIX, WINDOW
from reachsafe.identification.greybox import Effect, EffectValues, GreyBoxModel
from reachsafe.identification.identify import Fit, Identifier, TrajectoryData
from reachsafe.identification.logs import FlightLog, from_columns, read_log, read_logs
from reachsafe.identification.quality import noise_levels
from reachsafe.identification.report import IdentificationReport, summary
from reachsafe.identification.selector import EffectSelector, identify_log
from reachsafe.identification.settings import SelectionSettings

__all__ = ["PREFIX", "WINDOW", "Effect", "EffectSelector", "EffectValues", "Fit", "FlightLog", "GreyBoxModel",
           "IdentificationReport", "Identifier", "SelectionSettings", "TrajectoryData",
           "from_columns", "identify_log", "noise_levels", "read_log", "read_logs", "summary"]
