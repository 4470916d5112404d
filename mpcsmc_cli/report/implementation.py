"""The report's implementation section: the verified C exports (``mpcsmc export --verify``, ``mpcsmc verify``).

``report --export DIR`` copies each export folder's files into the report's ``data/exports/<name>/``;
this module formats their ``verification.json``: per exported controller and precision, the match with
the Python controller, the cost (instructions per step against the sample period at the target clock)
and the footprint. Nothing here computes a verdict: the verification did.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

from mpcsmc_cli.errors import InputError

if TYPE_CHECKING:
    from mpcsmc_cli.export.verify import Verification

EXPORTS_DIR = "exports"
VERIFICATION_FILE = "verification.json"
#: The files of an export folder copied into the report's data (the sources, their README and the verification).
COPIED = ("mpcsmc_controller.h", "mpcsmc_controller.c", "README.md", "export.json", "scenario.toml", VERIFICATION_FILE)


def check_exports(folders: Sequence[Path]) -> list[Path]:
    """The export folders of ``report --export``, each verified (InputError otherwise), before any work."""
    from mpcsmc_cli.export.verify import read_spec

    out = []
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise InputError("--export", "DIR", str(folder), "no such export folder")
        read_spec(folder)  # an mpcsmc export folder
        if _load(folder) is None:
            raise InputError(str(folder), None, None, "holds no verification.json (or one mpcsmc verify did not "
                             "write); run mpcsmc verify on it first")
        out.append(folder)
    return out


def copy_exports(folders: Sequence[Path], data_dir: Path) -> None:
    """Copy the export folders' files into ``data_dir/exports/<n>-<controller>-<precision>/``."""
    for n, folder in enumerate(folders, start=1):
        v = _load(Path(folder))
        dest = Path(data_dir) / EXPORTS_DIR / (f"{n}-export-" if v is None else
                                              f"{n}-{v.controller}-{v.precision}")
        dest.mkdir(parents=True, exist_ok=True)
        for name in COPIED:
            if (Path(folder) / name).is_file():
                shutil.copyfile(Path(folder) / name, dest / name)


def _load(folder: Path) -> "Verification | None":
    from mpcsmc_cli.export import load_verification

    return load_verification(folder)


def _g(v, fmt: str = ".3g", unit: str = "") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return format(v, fmt) + unit


def implementation_section(data_dir: str | Path) -> dict[str, Any] | None:
    """The section's rows from ``data_dir/exports/*/verification.json``, or None when there is none."""
    root = Path(data_dir) / EXPORTS_DIR
    if not root.is_dir():
        return None
    rows = []
    for sub in sorted(p for p in root.iterdir() if p.is_dir()):
        v = _load(sub)
        if v is None:
            continue
        ips = v.instructions_per_step
        mhz, ipc, Ts = v.target_mhz, v.ipc, v.Ts
        budget = Ts * mhz * 1e6 * (ipc or 1.0) if mhz and Ts else None
        fits = v.fits_Ts
        rows.append({
            "name": sub.name, "controller": v.controller, "precision": v.precision,
            "scenario": v.scenario, "steps": v.steps,
            "max_abs_du": _g(v.max_abs_du, ".2e", " V"), "max_rel": _g(v.max_rel_metric_diff, ".2e"),
            "ise_change": _g(None if v.ise_change is None else 100 * v.ise_change, ".3g", " %"),
            "u_ok": "yes" if v.u_within_u_max else "NO",
            "match": ("within 1e-9" if v.within_tolerance else "NOT within 1e-9")
            if v.within_tolerance is not None else "n/a (float)",
            "qp_iter": _g(v.qp_iterations_max, "d"),
            "ips": "not measured" if not ips else f"{ips.median:.0f} / {ips.max}",
            "budget": "n/a (no target_mhz)" if budget is None else f"{budget:.4g}",
            "fits": "n/a" if fits is None else ("yes" if fits else "NO"),
            "worst_us": _g(None if v.worst_step_s is None else v.worst_step_s * 1e6, ".3g", " µs"),
            "memory": f"{_g(v.text_bytes, 'd')} / {_g(v.data_bytes, 'd')} / {_g(v.bss_bytes, 'd')}",
            "stack": _g(v.stack_bytes, "d"), "state": _g(v.state_bytes, "d"),
            "fallbacks": f"{_g(v.fallbacks.python, '.0f')} / {_g(v.fallbacks.c, '.0f')}",
            "compiler": v.compiler, "reference": v.python_reference,
            "target": "" if not mhz else f"{mhz:g} MHz × {ipc or 1:g} IPC",
        })
    return {"rows": rows} if rows else None
