"""Diagnosis of measured records against the model (issue 5): baseline Eq. 11 fit, candidate causes
(shape, hysteresis, sensor lag, rock variability) decided on held-out stick-slip cycles, combined
extended model, simulation level, report. Entry point: ``python -m drillsim_ros diagnose``.
"""

from .core import DiagnoseOptions, Diagnosis, diagnose
from .io import DiagnosisInputError, Record, load_csv, load_record

__all__ = [
    "DiagnoseOptions",
    "Diagnosis",
    "DiagnosisInputError",
    "Record",
    "diagnose",
    "load_csv",
    "load_record",
]
