"""Reports: figures, run comparison with the full-system test, HTML pages, study reports.

Every public name of the layer's modules is importable from here; a module is imported
the first time one of its names is used (the modules themselves state their conventions).
"""

from rths._exports import lazy_exports

_EXPORTS = {
    "above_band_figure": ".run_figures",
    "above_band_measurement": ".run_report",
    "adaptive_summary": ".run_report",
    "bode_pairs": ".frf_figures",
    "compare_run": ".run_report",
    "frequency_error_text": ".run_report",
    "compensation_tracking_figure": ".compensation_figures",
    "compensator_gain_figure": ".compensation_figures",
    "design_nominal_compensator": ".study",
    "excited_lines": ".compensation_figures",
    "format_values": ".study",
    "frf_bode_figure": ".frf_figures",
    "frf_coherence_figure": ".frf_figures",
    "ground_force_figure": ".run_figures",
    "in_loop_transfer": ".run_report",
    "actuator_tracking": ".run_report",
    "MIN_DRIVE_SHARE": ".run_report",
    "tracking_prediction": ".run_report",
    "judged_against": ".planning",
    "MAX_BODE_PAIRS": ".frf_figures",
    "MIN_COHERENCE": ".compensation_figures",
    "MIN_DRIVE_PSD_RATIO": ".compensation_figures",
    "new_figure": ".plotting",
    "overview_figure": ".run_figures",
    "peak_near": ".run_report",
    "planning_report": ".planning",
    "robustness_figure": ".stability_figures",
    "rths_distribution_figures": ".study",
    "rths_rows": ".study",
    "RunComparison": ".run_report",
    "save_figure": ".plotting",
    "tracking_figure": ".run_figures",
    "variant_figures": ".planning",
    "write_compensation_figures": ".compensation_figures",
    "write_identification_figures": ".identification_figures",
    "write_index": ".html",
    "write_planning_figures": ".planning",
    "write_study_report": ".study",
}

__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
