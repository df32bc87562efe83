"""Virtual patient cohorts: sampling adults from log-normal priors, calibrating each one's b*
and carb ratio from its own model, and the cohort file (docs/cohort.md).

- :mod:`apsim.cohort.priors`: the priors (McGill's artificial-pancreas simulator, after
  Wilinska et al. 2010 and Boiroux et al. 2017) and their conversion to the simulator's units;
- :mod:`apsim.cohort.calibration`: b* from the steady state, the carb ratio from a 50 g meal;
- :mod:`apsim.cohort.sampling`: seeded draws with rejection and redraw;
- :mod:`apsim.cohort.files`: :class:`Cohort`, the file's text and :func:`load_cohort`.

This layer sits above :mod:`apsim.sim` and below :mod:`apsim.scenario`; it writes no files
(the CLI writes the text atomically).
"""

from apsim.cohort.calibration import calibrate, has_steady_state
from apsim.cohort.files import Cohort, cohort_text, load_cohort, parse_cohort
from apsim.cohort.priors import PRIORS, PRIORS_SOURCE, to_simulator
from apsim.cohort.sampling import sample_cohort

__all__ = [
    "Cohort",
    "PRIORS",
    "PRIORS_SOURCE",
    "calibrate",
    "cohort_text",
    "has_steady_state",
    "load_cohort",
    "parse_cohort",
    "sample_cohort",
    "to_simulator",
]
