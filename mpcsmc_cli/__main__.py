from mpcsmc_cli.cli import main

main()
