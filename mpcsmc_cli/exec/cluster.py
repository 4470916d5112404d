"""A Dask cluster as a place to run tasks: the scheduler's address, the connection, a backend.

An existing cluster (``dask scheduler`` and ``dask worker ADDR``; the workers
need ``mpcsmc_cli`` importable) is given by ``--scheduler-address
tcp://host:port`` or, without it, Dask's own ``DASK_SCHEDULER_ADDRESS``.
Connecting waits at most :data:`SCHEDULER_TIMEOUT_S` seconds; an unreachable
scheduler is an :class:`~mpcsmc_cli.errors.InputError` (one line, exit code
2), a scheduler lost during the run an
:class:`~mpcsmc_cli.errors.EnvironmentFailure` (exit 4). ``distributed`` is
imported only here and only when a cluster is asked for (its import takes
about a second).
"""

from __future__ import annotations

import contextlib
from typing import Any, Callable, Iterator, Sequence

from mpcsmc_cli.errors import EnvironmentFailure, InputError
from mpcsmc_cli.exec import environment

SCHEDULER_TIMEOUT_S = 10.0
"""Seconds to wait for a Dask scheduler before giving up (exit code 2)."""

ENV_SCHEDULER = environment.SCHEDULER.name

_address_source: dict[str, str] = {}  # address -> where it came from, for the one-line errors


def scheduler_address(explicit: str | None = None) -> str | None:
    """The Dask scheduler to use: ``explicit``, else ``$DASK_SCHEDULER_ADDRESS``, else None (local).

    Where the address came from (the option or the environment variable) is remembered, so an error
    about it names the source the user must fix.
    """
    if explicit is not None and explicit.strip():
        _address_source[explicit.strip()] = "--scheduler-address"
        return explicit.strip()
    env = environment.SCHEDULER.read().strip()
    if env:
        _address_source[env] = f"${ENV_SCHEDULER}"
    return env or None


def address_source(address: str) -> str:
    """``--scheduler-address`` or ``$DASK_SCHEDULER_ADDRESS``: where ``address`` came from."""
    return _address_source.get(address, "--scheduler-address")


def connect(address: str, timeout: float = SCHEDULER_TIMEOUT_S):
    """A ``distributed.Client`` on ``address``, or InputError within ``timeout`` seconds.

    The address is checked before a Client exists: a Client whose construction failed is closed by
    its ``__del__`` at exit, which waits 20 s and prints an ignored-exception traceback. So an
    unknown scheme (``http://``), ``tls://`` or ``wss://`` without TLS settings, and a TCP address
    where nothing listens are refused here, in one line naming the option or the environment
    variable the address came from.
    """
    import logging
    import socket

    from distributed import Client
    from distributed.comm import registry
    from distributed.comm.addressing import parse_address, parse_host_port

    source = address_source(address)

    def bad(reason: str) -> InputError:
        return InputError(source, "scheduler-address" if source.startswith("--") else None, address, reason)

    try:  # a malformed address fails here, before a Client exists (a half-made one complains at exit)
        scheme, location = parse_address(address)
        host_port = parse_host_port(location) if scheme in ("tcp", "tls", "ws", "wss") else None
    except (ValueError, TypeError) as exc:
        raise bad(f"not a Dask scheduler address such as tcp://host:8786 ({' '.join(str(exc).split())})") from None
    known = sorted(k for k in registry.backends if k != "inproc")
    if scheme not in known:
        raise bad(f"unknown scheme {scheme}://; a Dask scheduler address uses one of {', '.join(known)} "
                  "(e.g. tcp://host:8786)")
    security = None
    if scheme in ("tls", "wss"):
        from distributed.security import Security

        security = Security()  # from the Dask configuration (DASK_DISTRIBUTED__COMM__TLS__...)
        if security.get_connection_args("client").get("ssl_context") is None:
            raise bad(f"{scheme}:// needs TLS settings (a CA file and a client certificate in the Dask "
                      "configuration, e.g. DASK_DISTRIBUTED__COMM__TLS__CA_FILE, __CLIENT__CERT, __CLIENT__KEY)")
    if host_port is not None:
        try:  # nothing listening: refused at once (or after the timeout), without a Client
            socket.create_connection(host_port, timeout=timeout).close()
        except OSError as exc:
            detail = exc.strerror or exc.__class__.__name__
            raise bad(f"no Dask scheduler reachable within {timeout:g} s ({detail})") from None
    if scheme in ("tcp", "ws"):
        # something listens: is it a Dask scheduler? (an HTTP server there made the Client wait forever)
        reason = _not_a_scheduler(address, timeout)
        if reason is not None:
            raise bad(f"no Dask scheduler answered within {timeout:g} s ({reason})")
    # a failed connection logs retries at WARNING; the InputError below is the one line the user sees
    logger = logging.getLogger("distributed")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        kwargs = {"security": security} if security is not None else {}
        return Client(address, timeout=timeout, set_as_default=False, **kwargs)
    except Exception as exc:  # noqa: BLE001 - OSError, TimeoutError, ValueError (a malformed address), ...
        detail = " ".join(str(exc).split())[:160] or exc.__class__.__name__
        raise bad(f"no Dask scheduler reachable within {timeout:g} s ({exc.__class__.__name__}: {detail})") from None
    finally:
        logger.setLevel(level)


def _not_a_scheduler(address: str, timeout: float) -> str | None:
    """None when a Dask scheduler at ``address`` answers an ``identity`` request within ``timeout``
    seconds in all (connection, handshake and reply under one deadline), else why not."""
    import asyncio

    async def probe():
        from distributed.comm import connect as comm_connect

        comm = await comm_connect(address, timeout=timeout)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    try:
        with _quiet_distributed():
            reply = asyncio.run(asyncio.wait_for(probe(), timeout))
    except asyncio.TimeoutError:
        return "no answer to a Dask handshake: not a Dask scheduler?"
    except Exception as exc:  # noqa: BLE001 - CommClosedError, OSError, a protocol error
        return f"{exc.__class__.__name__}: {' '.join(str(exc).split())[:120]}"
    if not isinstance(reply, dict) or reply.get("type") != "Scheduler":
        return f"the server there is not a Dask scheduler (it answered {str(reply)[:60]!r})"
    return None


def _lost_scheduler_errors() -> tuple[type, ...]:
    """The exceptions of a scheduler connection that broke (not of a task): CommClosedError, a
    cancelled future, a timeout, an OSError of the connection."""
    from concurrent.futures import CancelledError

    types: list[type] = [CancelledError, TimeoutError, OSError]
    try:
        from distributed.comm.core import CommClosedError

        types.append(CommClosedError)
    except ImportError:  # pragma: no cover - every supported distributed has it
        pass
    try:
        from distributed.client import FutureCancelledError

        types.append(FutureCancelledError)
    except ImportError:
        pass
    return tuple(types)


@contextlib.contextmanager
def _quiet_distributed():
    """distributed's loggers (``distributed``, ``distributed.client``, ... each with its own level, and
    the handler on ``distributed`` that their records propagate to) silenced for the block."""
    import logging

    import distributed  # noqa: F401  (its import creates its loggers and sets their levels)

    loggers = [logging.getLogger("distributed")] + [
        logging.getLogger(name) for name in list(logging.root.manager.loggerDict) if name.startswith("distributed.")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def _call(fn: Callable[..., Any], args: tuple) -> Any:
    return fn(*args)


class DaskBackend:
    """Tasks on the Dask cluster at ``address`` (:class:`mpcsmc_cli.exec.tasks.Backend`).

    Cancelling (Ctrl-C, a failed task) cancels every future not yet finished before the client is
    closed, so the cluster is left with nothing of this run. distributed's loggers are silenced for
    the backend's life: it logs a lost connection at ERROR with a traceback, and the
    EnvironmentFailure raised instead is the one line.
    """

    def __init__(self, address: str):
        self.address = address
        self._quiet = contextlib.ExitStack()
        self._quiet.enter_context(_quiet_distributed())
        try:
            self._client = connect(address)
        except BaseException:
            self._quiet.close()
            raise
        self._futures: list = []

    def submit(self, fn: Callable[..., Any], args: tuple):
        # pure=False: every submission is a new key, so two runs never share results on the cluster
        fut = self._client.submit(_call, fn, args, pure=False)
        self._futures.append(fut)
        return fut

    def finished(self, handles: Sequence) -> Iterator[tuple[Any, Any]]:
        from distributed import as_completed

        lost = _lost_scheduler_errors()
        try:
            for fut in as_completed(list(handles), loop=self._client.loop):
                yield fut, fut.result()
        except lost as exc:
            if any(f.status == "error" for f in self._futures):
                raise  # a task's own error (OSError, ...), not the connection
            detail = " ".join(str(exc).split())[:160] or exc.__class__.__name__
            finished = sum(f.status == "finished" for f in self._futures)
            raise EnvironmentFailure(f"Dask scheduler {self.address}",
                                     f"lost during the run after {finished} of {len(self._futures)} tasks "
                                     f"({exc.__class__.__name__}: {detail}); no output written") from None

    def cancel(self) -> None:
        if self._futures:
            try:
                self._client.cancel(self._futures, force=True)
            except Exception:  # noqa: BLE001 - the scheduler may be gone
                pass
        self.close()

    def close(self) -> None:
        try:
            self._client.close(timeout=2)
        except Exception:  # noqa: BLE001 - closing a client whose scheduler is gone
            pass
        finally:
            self._quiet.close()


__all__ = ["DaskBackend", "ENV_SCHEDULER", "SCHEDULER_TIMEOUT_S", "address_source", "connect", "scheduler_address"]
