"""The system C compiler: found once for every part that compiles C (the export's files, the MPC's C solve).

A tool of the operating system, so it lives in the room that talks to it (:mod:`mpcsmc_cli.exec`); the
compiler is ``$CC`` (split like a shell word list), else ``cc``.
"""

from __future__ import annotations

import shlex
import shutil
import subprocess

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.exec import environment


def compiler() -> list[str]:
    """$CC (split like a shell word list), else ``cc``; an InputError when it cannot be found."""
    cc = environment.CC.read().strip()
    words = shlex.split(cc) if cc else ["cc"]
    if shutil.which(words[0]) is None:
        where = "$CC" if cc else "cc"
        raise InputError(where, None, words[0], "no C compiler found (set CC to a C99 compiler)")
    return words


def compiler_version(cc: list[str]) -> str:
    try:
        out = subprocess.run([*cc, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return cc[0]
    return out.splitlines()[0].strip() if out.strip() else cc[0]
