"""An InputError raised in a worker process reaches the parent as the same one-line error.

compare --jobs N and the Dask runner send exceptions back by pickling them; an
exception whose __init__ takes more than the message could not be rebuilt, so
the pool broke and the user saw an internal error instead of the line naming
the key, the value and the file.
"""

from __future__ import annotations

import pickle
from concurrent.futures import ProcessPoolExecutor

import pytest

from mpcsmc_cli.errors import InputError


def _raise_input_error(value):
    raise InputError("worker.toml", "mpc.Np", value, "must be an integer >= 1")


def test_pickle_round_trip_keeps_every_field():
    err = InputError("s.toml", "plant.J", float("nan"), "must be finite")
    back = pickle.loads(pickle.dumps(err))
    assert type(back) is InputError
    assert (back.source, back.key, back.reason) == ("s.toml", "plant.J", "must be finite")
    assert str(back) == str(err) == "s.toml: plant.J = nan: must be finite"


def test_raised_in_a_process_pool_worker_it_arrives_as_input_error():
    with ProcessPoolExecutor(max_workers=1) as pool:
        with pytest.raises(InputError) as info:
            pool.submit(_raise_input_error, -3).result(timeout=60)
    assert str(info.value) == "worker.toml: mpc.Np = -3: must be an integer >= 1"
