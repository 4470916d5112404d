"""The command line's seams: ``cli/deferred.py`` names only what exists, and command modules share helpers only.

A name in :data:`mpcsmc_cli.cli.deferred.DEFERRED` is resolved when its command runs, so a typo
there would pass every test that does not run that command; this resolves every one. The command
modules may import ``cli.common``, ``cli.options``, ``cli.tables`` and ``cli.deferred`` but not each
other (``cli/__init__`` imports each one to register it).
"""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import pytest

from mpcsmc_cli.cli import deferred

CLI = Path(__file__).resolve().parents[1] / "mpcsmc_cli" / "cli"
SHARED = {"common", "options", "tables", "deferred"}


def test_every_deferred_name_resolves_in_its_home():
    missing = [f"{name} ({home})" for name, home in deferred.DEFERRED.items()
               if not hasattr(importlib.import_module(home), deferred._RENAMED.get(name, name))]
    assert missing == []


def test_a_name_not_listed_is_an_attribute_error():
    with pytest.raises(AttributeError, match="not in DEFERRED"):
        deferred.no_such_function  # noqa: B018


def test_command_modules_import_only_the_shared_helpers():
    found = []
    for path in sorted(CLI.glob("*.py")):
        if path.name == "__init__.py":
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module:
                targets = ([f"{node.module}.{a.name}" for a in node.names] if node.module == "mpcsmc_cli.cli"
                           else [node.module])
                for t in targets:
                    if t.startswith("mpcsmc_cli.cli.") and t.split(".")[2] not in SHARED:
                        found.append(f"{path.name}: {t}")
    assert found == []
