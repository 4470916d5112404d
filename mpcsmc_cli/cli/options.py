"""Command-line option parsing shared by the commands: name lists and seed options.

Text in, validated values out (:class:`~mpcsmc_cli.errors.InputError` naming the
option otherwise). The library's own validation of seeds
(:func:`mpcsmc_cli.comparison.check_seeds`) is what every parsed seed goes through.
"""

from __future__ import annotations

from mpcsmc_cli.cli import deferred as lib
from mpcsmc_cli.cli.common import load
from mpcsmc_cli.errors import InputError
from mpcsmc_cli.stats import DEFAULT_SEEDS


def parse_name_list(text: str, option: str = "--controllers") -> list[str]:
    """Split ``"hybrid, pid"`` into names (empty items are an :class:`InputError`)."""
    names = [part.strip() for part in str(text).split(",")]
    if not names or any(not n for n in names):
        raise InputError(option, option.lstrip("-"), text, "expected a comma-separated list of names")
    return names


def parse_seed_list(text: str) -> list[int]:
    """Split ``"1,2,3"`` into distinct non-negative integer seeds."""
    seeds = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            seed = int(part)
        except ValueError:
            raise InputError("--seed-list", "seed", part, "expected comma-separated integers, e.g. 1,2,3") from None
        seeds.append(seed)
    return lib.check_seeds(seeds, "--seed-list")


def seeds_from_options(n_seeds: int | None = None, seed_list: str | None = None, default: int = DEFAULT_SEEDS) -> list[int]:
    """``--seeds N`` gives 0..N−1; ``--seed-list 1,2,3`` gives those; not both."""
    if n_seeds is not None and seed_list is not None:
        raise InputError("--seeds", "seeds", n_seeds, "give either --seeds N or --seed-list, not both")
    if seed_list is not None:
        return parse_seed_list(seed_list)
    n = default if n_seeds is None else n_seeds
    if n < 1:
        raise InputError("--seeds", "seeds", n, "must be >= 1")
    if n > lib.MAX_SEEDS:
        raise InputError("--seeds", "seeds", n, f"at most {lib.MAX_SEEDS} seeds per comparison")
    return list(range(n))


def tuned_variants(sc, specs: list[str]) -> dict:
    """``--tuned CONTROLLER=FILE`` options → {label: (tuned scenario, controller)} (InputError when bad)."""
    out: dict = {}
    for spec in specs:
        controller, sep, path = spec.partition("=")
        if not sep or not controller.strip() or not path.strip():
            raise InputError("--tuned", "tuned", spec, "expected CONTROLLER=FILE, e.g. pid=tuned.toml")
        controller = controller.strip()
        lib.make_controller(controller)
        label, variant = lib.tuned_variant(sc, controller, load(path.strip(), []))
        out[label] = variant
    return out


__all__ = ["parse_name_list", "parse_seed_list", "seeds_from_options", "tuned_variants"]
