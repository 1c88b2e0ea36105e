"""`python -m actors.evaluate`: the SPEC section 5 protocol, every method on the same seeds, side by side.

A work unit is (method, map seed, episode seed); every method runs the same units. Finished episodes are
appended to OUT/episodes-<method>.csv as they arrive, so an interrupted run resumes where it stopped (a rerun
skips completed units; a torn last line from a crash is dropped). Then the summary: means with 95 %
intervals (Wilson for rates; for the other metrics a bootstrap that resamples whole maps, because episodes
on one map are correlated), the paper's Table I beside ours, bar and scatter plots, and a gallery of
rendered episodes. See docs/evaluation.md.

    python -m actors.evaluate --methods pf-fov vfh dwa greedy --reduced --out docs/results/reduced
    python -m actors.evaluate --methods pf-fov haven --checkpoint haven=runs/a/checkpoint.pt --out runs/eval
"""

# The package's modules, by role: config (EvalConfig), stats (intervals, summaries), results (the per-episode
# CSVs and resume), workers (methods, tasks, the worker pool), progress, tables (CSV, Markdown, LaTeX and the
# paper's numbers), plots, protocol (the run and the command line).

from actors.evaluate.config import FULL_EPISODES, FULL_MAPS, ORACLE, REDUCED_EPISODES, REDUCED_MAPS, EvalConfig, validate
from actors.evaluate.protocol import EvalReport, evaluate, main, summary_command, write_outputs
from actors.evaluate.results import (
    ID_COLUMNS, METRIC_COLUMNS, TIMING_COLUMNS, LoadedRows, ResultsFileError, ResultsWriter, load_rows,
)
from actors.evaluate.stats import (
    METRICS, MethodSummary, Metric, MetricSummary, cluster_bootstrap_interval, paired_difference, regret_to_oracle,
    summarize, wilson_interval, z_value,
)
from actors.evaluate.tables import (
    AUTHORS_SOURCE, PAPER_NAMES, PAPER_SOURCE, Reference, load_reference, method_label, summary_csv, summary_latex,
    summary_markdown,
)
from actors.evaluate.workers import MethodSpec, Runner, Task, build_methods, parse_method_options

__all__ = [
    "AUTHORS_SOURCE", "FULL_EPISODES", "FULL_MAPS", "ID_COLUMNS", "METRICS", "METRIC_COLUMNS", "ORACLE", "PAPER_NAMES",
    "PAPER_SOURCE", "REDUCED_EPISODES", "REDUCED_MAPS", "TIMING_COLUMNS", "EvalConfig", "EvalReport", "LoadedRows",
    "MethodSpec", "MethodSummary", "Metric", "MetricSummary", "Reference", "ResultsFileError", "ResultsWriter", "Runner",
    "Task", "build_methods", "cluster_bootstrap_interval", "evaluate", "load_reference", "load_rows", "main", "summary_command",
    "method_label", "paired_difference", "parse_method_options", "regret_to_oracle", "summarize", "summary_csv", "summary_latex",
    "summary_markdown", "validate", "wilson_interval", "write_outputs", "z_value",
]
