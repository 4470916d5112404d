"""Where the bundled scenarios and templates are.

In a wheel they are copied into ``mpcsmc_cli/_data/`` (see pyproject.toml);
in a source checkout or an editable install they are the top-level
``scenarios/`` and ``templates/`` folders of the repository.
"""

from __future__ import annotations

from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def data_dir(name: str) -> Path:
    """The folder ``scenarios`` or ``templates``, installed or in the checkout."""
    installed = _PACKAGE / "_data" / name
    if installed.is_dir():
        return installed
    return _PACKAGE.parent / name


def bundled_scenario_names() -> list[str]:
    return sorted(p.stem for p in data_dir("scenarios").glob("*.toml"))


def bundled_scenario_path(name: str) -> Path | None:
    p = data_dir("scenarios") / f"{name}.toml"
    return p if p.is_file() else None


def templates_dir() -> Path:
    return data_dir("templates")
