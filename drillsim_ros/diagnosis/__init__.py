"""Diagnosis of measured records against the model (issues 5, 10).

The modules follow the record down the pipeline:

1. ``record.py``  the Record and its format/plausibility checks; ``io.py`` / ``mcap_input.py`` read
   CSV / MCAP into it;
2. ``segment.py`` stick-slip cycles, slip samples, the transition guard, the stick-slip signature;
3. ``chain.py``   the measurement-chain model (block average, smoothing, torque lag/delay), used by
   the fitter and by the synthetic generator alike;
4. ``fitting.py`` the laws (Eq. 11/12/13) + chain fitted on the slip phases;
5. ``selection.py`` all subsets of the candidate causes on held-out cycles;
6. ``simulate.py`` calibration and score at the dynamics level (Simulator); ``rig_id.py`` a lumped
   rig identified from the record when the string config does not apply;
7. ``pipeline.py`` runs the stages and builds the JSON; ``report.py`` the report; ``cli.py`` the CLI.

``synthetic.py`` makes test records (Simulator + chain) with hidden effects.
Entry point: ``python -m drillsim_ros diagnose``.
"""

from .io import load_csv, load_record
from .pipeline import DiagnoseOptions, Diagnosis, diagnose
from .record import DiagnosisInputError, Record

__all__ = [
    "DiagnoseOptions",
    "Diagnosis",
    "DiagnosisInputError",
    "Record",
    "diagnose",
    "load_csv",
    "load_record",
]
