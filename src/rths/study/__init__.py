"""Studies: batches of the same computation over design variants and uncertain parameters.

- :mod:`rths.study.spec` — keys, values, distributions, the grid, the samples, the seeds
- :mod:`rths.study.tasks` — the planning task (batched over variants)
- :mod:`rths.study.execution` — running tasks in this process or on Dask
- :mod:`rths.study.results` — the study folder: manifest, journal, tables
- :mod:`rths.study.aggregate` — distributions of RTHS errors over the samples
"""

from rths.study.aggregate import resonance_statistics
from rths.study.execution import (
    Counts,
    StudyTask,
    report_counts,
    run_in_process,
    run_on_dask,
)
from rths.study.results import StudyStore, flatten_row
from rths.study.spec import StudySpec, Variant, build_variant_config
from rths.study.tasks import plan_rows

__all__ = [
    "Counts",
    "StudySpec",
    "StudyStore",
    "StudyTask",
    "Variant",
    "build_variant_config",
    "flatten_row",
    "plan_rows",
    "report_counts",
    "resonance_statistics",
    "run_in_process",
    "run_on_dask",
]
