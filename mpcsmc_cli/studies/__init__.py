"""Studies: the services a command calls, each from a resolved scenario to a typed record (and its files).

:mod:`mpcsmc_cli.studies.compare` runs the analysis, the comparison over seeds and saves them
(``mpcsmc compare`` and ``mpcsmc report`` both call it).
"""
