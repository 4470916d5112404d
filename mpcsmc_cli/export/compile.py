"""The system C compiler and binutils on an export folder: a shared library for ctypes, the strict object
file and its figures (sizes, stack, symbols), and the instructions per step counted by callgrind.

Every tool is a real subprocess; a missing compiler is an :class:`~mpcsmc_cli.errors.InputError`
(one line, exit 2), a missing ``size``/``nm``/``valgrind`` makes its figure ``None`` ("not measured").
"""

from __future__ import annotations

import os
import re
import shutil
import statistics
import subprocess
from dataclasses import dataclass
from pathlib import Path

from mpcsmc_cli.errors import InputError
from mpcsmc_cli.exec.toolchain import compiler, compiler_version  # noqa: F401 (the export's API)

STRICT_FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic")
#: Symbols the controller's object must not reference: allocation and I/O.
FORBIDDEN_SYMBOLS = ("malloc", "calloc", "realloc", "free", "printf", "fprintf", "sprintf", "snprintf", "puts",
                     "fopen", "fwrite", "fread", "exit", "abort")


def _run(cmd: list[str], cwd: Path, what: str) -> subprocess.CompletedProcess:
    try:
        proc = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=600)
    except OSError as exc:
        raise InputError(cmd[0], None, None, f"cannot run the {what}: {exc.strerror or exc}") from None
    if proc.returncode != 0:
        detail = " ".join((proc.stderr or proc.stdout).split())[:400]
        raise InputError(str(cwd), None, None, f"the {what} failed ({' '.join(cmd)}): {detail}")
    return proc


def shared_library(src: Path, work: Path, cc: list[str]) -> Path:
    """libmpcsmc_controller.so in ``work`` from src/mpcsmc_controller.c (-O2, no fast-math, no FP contraction)."""
    lib = work / "libmpcsmc_controller.so"
    _run([*cc, "-std=c99", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-o", str(lib),
          str(src / "mpcsmc_controller.c"), "-lm"], work, "C compiler")
    return lib


@dataclass(frozen=True)
class ObjectFacts:
    """The strict build's object file and what binutils say of it."""

    path: Path
    text_bytes: int | None
    data_bytes: int | None
    bss_bytes: int | None
    stack_bytes: int | None
    stack_note: str
    undefined: tuple[str, ...] | None
    forbidden: tuple[str, ...] | None


def strict_object(src: Path, work: Path, cc: list[str]) -> ObjectFacts:
    """Compile with :data:`STRICT_FLAGS` (a warning is an error) and -fstack-usage; read size, nm, the .su file."""
    obj = work / "mpcsmc_controller.o"
    _run([*cc, *STRICT_FLAGS, "-ffp-contract=off", "-fstack-usage", "-c", "-o", str(obj),
          str(src / "mpcsmc_controller.c")], work, "strict C compile")
    text = data = bss = None
    if shutil.which("size"):
        out = subprocess.run(["size", str(obj)], capture_output=True, text=True).stdout.splitlines()
        if len(out) >= 2:
            text, data, bss = (int(v) for v in out[1].split()[:3])
    undefined = forbidden = None
    if shutil.which("nm"):
        out = subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True).stdout
        undefined = tuple(sorted({line.split()[-1].split("@")[0] for line in out.splitlines() if line.strip()}))
        forbidden = tuple(s for s in undefined if s in FORBIDDEN_SYMBOLS)
    stack, note = _stack(obj.with_suffix(".su"))
    return ObjectFacts(obj, text, data, bss, stack, note, undefined, forbidden)


def _stack(su: Path) -> tuple[int | None, str]:
    """(bytes, how): the sum of every function's static frame (an upper bound of any call chain: the code has
    no recursion and no function pointers), or None when a frame is not static."""
    try:
        lines = su.read_text().splitlines()
    except OSError:
        return None, "not measured (no -fstack-usage output)"
    total, worst = 0, ("", 0)
    for line in lines:
        parts = line.split("\t")
        if len(parts) < 3:
            continue
        n, kind = int(parts[1]), parts[2]
        if "dynamic" in kind and "bounded" not in kind:
            return None, f"not bounded: {parts[0]} has a dynamic frame"
        total += n
        if n > worst[1]:
            worst = (parts[0].rsplit(":", 1)[-1], n)
    return total, (f"at most {total} bytes (the sum of every function's static frame, -fstack-usage; the largest "
                   f"{worst[1]} bytes in {worst[0]})")


DRIVER = r"""
/* callgrind driver: replays recorded inputs through mpcsmc_step (not part of the export) */
#include <stdio.h>
#include "mpcsmc_controller.h"
static mpcsmc_state st;
int main(int argc, char **argv)
{
    static mpcsmc_real buf[%(row)d];
    long n = 0;
    FILE *f;
    if (argc < 2 || !(f = fopen(argv[1], "rb"))) return 2;
    mpcsmc_init(&st);
    while (fread(buf, sizeof(mpcsmc_real), %(row)d, f) == %(row)d) {
        mpcsmc_diag d;
        mpcsmc_step(&st, buf[0], buf + 1, buf + 4, buf + 4 + %(p1)d, buf + 4 + 2 * %(p1)d, &d);
        ++n;
    }
    fclose(f);
    return n > 0 ? 0 : 3;
}
"""


def instructions_per_step(src: Path, work: Path, cc: list[str], inputs, preview: int, ctype: str) -> dict | None:
    """{median, max, steps} of the instructions of mpcsmc_step, one count per recorded sample, by callgrind
    (deterministic); None without valgrind.

    ``inputs``: an array (steps, 4 + 3 (preview + 1)) of t, x, r, rd, rdd as the C run received them.
    """
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        return None
    import numpy as np

    p1 = preview + 1
    row = 4 + 3 * p1
    (work / "driver.c").write_text(DRIVER % {"row": row, "p1": p1})
    exe = work / "driver"
    _run([*cc, "-std=c99", "-O2", "-ffp-contract=off", "-I", str(src), "-o", str(exe), str(work / "driver.c"),
          str(src / "mpcsmc_controller.c"), "-lm"], work, "C compiler (callgrind driver)")
    data = np.ascontiguousarray(inputs, dtype=np.float32 if ctype == "float" else np.float64)
    (work / "inputs.bin").write_bytes(data.tobytes())
    out = work / "callgrind.out"
    _run([valgrind, "--tool=callgrind", f"--callgrind-out-file={out}", "--toggle-collect=mpcsmc_step",
          "--dump-after=mpcsmc_step", "--combine-dumps=yes", "--collect-atstart=no", str(exe),
          str(work / "inputs.bin")], work, "valgrind callgrind run")
    counts = _parts(out)
    if len(counts) < len(data):
        return None
    counts = counts[: len(data)]
    return {"median": float(statistics.median(counts)), "max": int(max(counts)), "steps": len(counts)}


def _parts(path: Path) -> list[int]:
    """The instruction total of every dump part of a combined callgrind file (in order)."""
    counts = []
    for line in path.read_text().splitlines():
        m = re.match(r"^summary:\s+(\d+)", line)
        if m:
            counts.append(int(m.group(1)))
    return counts
