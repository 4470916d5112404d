"""The library the commands call, imported when a command runs, not when the command line starts.

Why deferred: ``mpcsmc --help`` must answer within 0.3 s (best of five fresh
processes; 0.28 s on the two shared cores). The command modules are all imported
to build the help, and importing the library with them costs more than the whole
budget (``python -X importtime``, after ``import mpcsmc_cli.cli``: the
comparison 0.55 s, the results or metrics 0.2 s each, both through numpy; rich's
console and tables 45-70 ms; ``importlib.metadata`` is read for ``--version``
only). So a command module imports at its top only typer, the shared helpers
(``cli.common``, ``cli.options``) and the light modules that import no
third-party package (errors, labels, stats, resources, exec.signals, exec.environment, numerics), and
reaches everything else through this module::

    from mpcsmc_cli.cli import deferred as lib
    lib.compare_study(...)        # imports mpcsmc_cli.studies.compare on first use

:data:`DEFERRED` is the one list of those names and their homes. Each access
reads the attribute from its module, so a test that replaces it there is obeyed.
"""

from __future__ import annotations

import importlib
from typing import Any

DEFERRED: dict[str, str] = {
    # the services and what the commands print from
    "compare_study": "mpcsmc_cli.studies.compare",
    "report_from_folder": "mpcsmc_cli.report.build",
    "report_from_scenario": "mpcsmc_cli.report.build",
    "check_report_dest": "mpcsmc_cli.report.build",
    "check_saved_baseline": "mpcsmc_cli.report.build",
    "default_report_dir": "mpcsmc_cli.report.build",
    "peek_scenario_name": "mpcsmc_cli.report.build",
    "read_identification": "mpcsmc_cli.report.identification",
    "run_robust": "mpcsmc_cli.robust",
    "save_robust": "mpcsmc_cli.robust",
    "check_controllers": "mpcsmc_cli.robust",
    "parse_spec": "mpcsmc_cli.robust",
    "tune": "mpcsmc_cli.tune",
    "check_budget": "mpcsmc_cli.tune",
    "default_budget": "mpcsmc_cli.tune",
    "resolve_parameters": "mpcsmc_cli.tune",
    "simulate": "mpcsmc_cli.simulation",
    "save_result": "mpcsmc_cli.results",
    "evaluate_specs": "mpcsmc_cli.specs",
    "format_spec_rows": "mpcsmc_cli.specs",
    "load_scenario": "mpcsmc_cli.scenario",
    "scenario_warnings": "mpcsmc_cli.scenario",
    "dump_scenario": "mpcsmc_cli.scenario",
    "read_scenario_file": "mpcsmc_cli.scenario",
    "resolve_scenario_path": "mpcsmc_cli.scenario",
    "scenario_schema": "mpcsmc_cli.schema",
    "format_default": "mpcsmc_cli.schema",
    "validate_log": "mpcsmc_cli.ident.fit",
    "read_log": "mpcsmc_cli.ident.log",
    "parse_columns": "mpcsmc_cli.ident.log",
    "parse_scales": "mpcsmc_cli.ident.log",
    "base_values": "mpcsmc_cli.ident.scenario_out",
    "ExportSpec": "mpcsmc_cli.export",
    "export_folder": "mpcsmc_cli.export",
    "verify_folder": "mpcsmc_cli.export",
    "EXPORTABLE": "mpcsmc_cli.export.render",
    "PRECISIONS": "mpcsmc_cli.export.render",
    "FIXABLE": "mpcsmc_cli.ident.fit",
    "identify": "mpcsmc_cli.ident.fit",
    "plan": "mpcsmc_cli.ident.fit",
    "validation_fit": "mpcsmc_cli.ident.fit",
    "with_validation": "mpcsmc_cli.ident.fit",
    "identified_scenario": "mpcsmc_cli.ident.scenario_out",
    "scenario_text": "mpcsmc_cli.ident.scenario_out",
    "check_sidecar": "mpcsmc_cli.ident.scenario_out",
    "sidecar_path": "mpcsmc_cli.ident.scenario_out",
    "write_sidecar": "mpcsmc_cli.ident.scenario_out",
    "analyze": "mpcsmc_cli.analysis",
    "bound_time_estimate": "mpcsmc_cli.analysis",
    "FAIL_ON": "mpcsmc_cli.analysis.checks",
    "gate_failed": "mpcsmc_cli.analysis.checks",
    "resolve_controllers": "mpcsmc_cli.comparison",
    "tuned_variant": "mpcsmc_cli.comparison",
    "check_seeds": "mpcsmc_cli.comparison",
    "MAX_SEEDS": "mpcsmc_cli.comparison",
    "check_jobs": "mpcsmc_cli.exec.tasks",
    "scheduler_address": "mpcsmc_cli.exec.cluster",
    "make_controller": "mpcsmc_cli.controllers",
    "dumps_json": "mpcsmc_cli.results",
    "check_output_destination": "mpcsmc_cli.results",
    "check_output_file": "mpcsmc_cli.results",
    "write_file_atomic": "mpcsmc_cli.results",
    "metric_labels": "mpcsmc_cli.metrics",
    "HEADLINE_EFFORT_METRICS": "mpcsmc_cli.metrics",
    "HEADLINE_TRACKING_METRICS": "mpcsmc_cli.metrics",
    "step_metric_labels": "mpcsmc_cli.metrics",
    "unsettled_step_warning": "mpcsmc_cli.metrics",
    "quantity_unit": "mpcsmc_cli.tracking",
    # rich, for the tables a command prints
    "Console": "rich.console",
    "escape": "rich.markup",
    "Text": "rich.text",
    "Progress": "rich.progress",
    "BarColumn": "rich.progress",
    "TextColumn": "rich.progress",
    "TimeElapsedColumn": "rich.progress",
    # the package metadata, for --version only
    "version": "importlib.metadata",
    "PackageNotFoundError": "importlib.metadata",
    "Table": "mpcsmc_cli.cli.tables",
}

_RENAMED = {"quantity_unit": "unit"}  # a name the commands read under another name than its home's


def __getattr__(name: str) -> Any:
    home = DEFERRED.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r} (not in DEFERRED)")
    return getattr(importlib.import_module(home), _RENAMED.get(name, name))


def __dir__() -> list[str]:
    return sorted([*globals(), *DEFERRED])
