# The signal handlers first: a Ctrl-C or SIGTERM while the CLI's modules load must end as
# an interrupt (130, one line), not as a KeyboardInterrupt traceback.
from mpcsmc_cli.exec.signals import interrupts

interrupts.install()

try:
    from mpcsmc_cli.cli import main
except KeyboardInterrupt:
    interrupts.report()
    raise SystemExit(interrupts.exit_code()) from None

main()
