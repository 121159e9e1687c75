"""The study: sweeps of runs (``sweep``), the presets and the report made from a study's runs
(``reproduce``), the digests of run directories (``digest``) and the benchmark (``benchmark``).

It may import every room below it: runs, drivers, formats, the engine, analysis and viz. The
public names of ``reproduce`` are re-exported here (``vertexflow.study.docs_tables``, ...),
imported on first use so that a sweep's workers import only what a run needs.
"""

__all__ = [
    "MEASURED", "TEAR_MARGIN", "censor_time", "trim_run_data", "INDEX_FILE", "RUNS_DIR", "Sweep", "SweepError",
    "run_dir", "run_state", "REPORT_DIR", "Block", "Preset", "SLOWEST_RECORDING", "QUASISTATIC", "PRESETS",
    "CONVENTION_NAMES", "preset_sweep", "digest_of_run", "study_digests", "group_label", "split_pairs",
    "build_report", "COLLAPSE_PER_RUN", "COLLAPSE_SNAPSHOTS", "COLLAPSE_BONDS", "COLLAPSE_CACHE", "MOVIE_FRAMES",
    "study_cost", "CAPTIONS", "OPTIONAL_CAPTIONS", "fixed_step_estimate", "cost", "COMPARE_FIRST",
    "compare_studies", "HEADLINE", "HEADLINE_ALWAYS", "headline_table", "docs_tables",
]


def __getattr__(name):
    if name in __all__:
        from . import reproduce

        return getattr(reproduce, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
