"""The plant FMU's slave script.

Package data, not an importable module of this package: it imports its physics under the
unique name the FMU build gives it (fmu_setm.fmi.build), so that it runs in any FMI
master without this package installed.
"""
