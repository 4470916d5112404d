# The signal handlers first: a Ctrl-C or SIGTERM while the CLI's modules load must end as
# an interrupt (130, one line), not as a KeyboardInterrupt traceback.
from mpcsmc_cli import signals as _signals

_signals.install()

try:
    from mpcsmc_cli.cli import main
except KeyboardInterrupt:
    _signals.report_interrupt()
    raise SystemExit(_signals.exit_code()) from None

main()
