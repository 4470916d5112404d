"""``mpcsmc export``: a controller of a scenario as embedded C99, and its verification in the closed loop.

:func:`export_folder` writes an export folder (``mpcsmc_controller.h``/``.c``, ``README.md``, the resolved
``scenario.toml`` and ``export.json``; marked as an mpcsmc ``export`` output, written atomically, a foreign
folder refused unless ``force``), optionally verified before it is renamed into place;
:func:`verify_folder` verifies an existing export folder and writes its ``verification.json``.

Modules: :mod:`.render` (the constants and the jinja2 templates), :mod:`.compile` (compiler, binutils,
callgrind), :mod:`.load` (the ctypes controller), :mod:`.verify` (the closed-loop comparison).
"""

from __future__ import annotations

import json
from pathlib import Path

from mpcsmc_cli.export.render import EXPORTABLE, ExportSpec
from mpcsmc_cli.export.verify import EXPORT_FILE, SCENARIO_FILE, VERIFICATION_FILE, Verification

__all__ = ["EXPORTABLE", "ExportSpec", "Verification", "export_folder", "verify_folder"]


def _facts(src: Path) -> dict:
    """The footprint for README.md, measured with the system compiler when there is one."""
    import tempfile

    from mpcsmc_cli.errors import InputError
    import mpcsmc_cli.export.compile as cbuild

    none = {"state_bytes": "not measured (no C compiler)", "compiler": "none found",
            "size_line": "not measured (no C compiler)", "stack_line": "not measured (no C compiler)"}
    try:
        cc = cbuild.compiler()
    except InputError:
        return none
    with tempfile.TemporaryDirectory(prefix="mpcsmc-export-") as tmp:
        work = Path(tmp)
        obj = cbuild.strict_object(src, work, cc)  # -Werror: a warning is a bug of the export, reported
        lib = cbuild.shared_library(src, work, cc)
        import ctypes

        dll = ctypes.CDLL(str(lib))
        dll.mpcsmc_state_size.restype = ctypes.c_ulong
        state = int(dll.mpcsmc_state_size())
        version = cbuild.compiler_version(cc)
    size = ("not measured (no size)" if obj.text_bytes is None else
            f"text {obj.text_bytes} B, data {obj.data_bytes} B, bss {obj.bss_bytes} B")
    return {"state_bytes": state, "compiler": version, "size_line": size, "stack_line": obj.stack_note}


def export_folder(scenario, spec: ExportSpec, out: Path, force: bool = False, verify: bool = False,
                  measure_cost: bool = True) -> Verification | None:
    """Write the export of ``spec.controller`` for ``scenario`` into ``out``; with ``verify``, verify it
    first (the folder then holds ``verification.json``) and return the :class:`Verification`."""
    from mpcsmc_cli.export.render import render_readme, render_sources
    from mpcsmc_cli.results import atomic_folder, check_output_destination, dumps_json
    from mpcsmc_cli.scenario import dump_scenario

    out = Path(out)
    check_output_destination(out, "export", force)
    sources = render_sources(scenario, spec)  # refuses an unsupported configuration before anything is written
    if verify:
        import mpcsmc_cli.export.compile as cbuild

        cbuild.compiler()  # a missing compiler is reported before anything is written
    result = None
    with atomic_folder(out, "export", force) as tmp:
        for name, text in sources.items():
            (tmp / name).write_text(text, encoding="utf-8")
        (tmp / SCENARIO_FILE).write_text(dump_scenario(scenario), encoding="utf-8")
        (tmp / EXPORT_FILE).write_text(dumps_json({"controller": spec.controller, "precision": spec.precision,
                                                   "qp_max_iter": spec.qp_max_iter,
                                                   "qp_max_primal": spec.qp_max_primal}), encoding="utf-8")
        if verify:  # (its compiles give the README's footprint too)
            from mpcsmc_cli.export.verify import verify as run_verify

            result = run_verify(tmp, measure_cost=measure_cost)
            (tmp / VERIFICATION_FILE).write_text(dumps_json(result.to_json()), encoding="utf-8")
            facts = {"state_bytes": result.state_bytes, "compiler": result.compiler, "stack_line": result.stack_note,
                     "size_line": ("not measured (no size)" if result.text_bytes is None else
                                   f"text {result.text_bytes} B, data {result.data_bytes} B, bss {result.bss_bytes} B")}
            ips = result.instructions_per_step
            if ips is not None:
                facts["cost_line"] = f"median {ips.median:.0f}, max {ips.max} over {ips.steps} samples"
        else:
            facts = _facts(tmp)
        (tmp / "README.md").write_text(render_readme(scenario, spec, facts), encoding="utf-8")
    return result


def verify_folder(folder: Path, measure_cost: bool = True) -> Verification:
    """Verify an existing export folder and write its ``verification.json`` (atomically)."""
    from mpcsmc_cli.export.verify import verify as run_verify
    from mpcsmc_cli.results import dumps_json, write_file_atomic

    folder = Path(folder)
    result = run_verify(folder, measure_cost=measure_cost)
    write_file_atomic(folder / VERIFICATION_FILE, dumps_json(result.to_json()), force=True)
    return result


def load_verification(folder: Path) -> Verification | None:
    """The saved ``verification.json`` of an export folder, or None (no file, not JSON, not a verification)."""
    from pydantic import ValidationError

    try:
        return Verification.from_json(json.loads((Path(folder) / VERIFICATION_FILE).read_text(encoding="utf-8")))
    except (OSError, ValueError, TypeError, ValidationError):
        return None
