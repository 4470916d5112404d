"""Command-line option parsing shared by the commands: name lists and seed options.

Text in, validated values out (:class:`~mpcsmc_cli.errors.InputError` naming the
option otherwise). The library's own validation of seeds
(:func:`mpcsmc_cli.comparison.check_seeds`) is what every parsed seed goes through.
"""

from __future__ import annotations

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
    from mpcsmc_cli.comparison import check_seeds

    return check_seeds(seeds, "--seed-list")


def seeds_from_options(n_seeds: int | None = None, seed_list: str | None = None, default: int = DEFAULT_SEEDS) -> list[int]:
    """``--seeds N`` gives 0..N−1; ``--seed-list 1,2,3`` gives those; not both."""
    if n_seeds is not None and seed_list is not None:
        raise InputError("--seeds", "seeds", n_seeds, "give either --seeds N or --seed-list, not both")
    if seed_list is not None:
        return parse_seed_list(seed_list)
    from mpcsmc_cli.comparison import MAX_SEEDS

    n = default if n_seeds is None else n_seeds
    if n < 1:
        raise InputError("--seeds", "seeds", n, "must be >= 1")
    if n > MAX_SEEDS:
        raise InputError("--seeds", "seeds", n, f"at most {MAX_SEEDS} seeds per comparison")
    return list(range(n))


__all__ = ["parse_name_list", "parse_seed_list", "seeds_from_options"]
