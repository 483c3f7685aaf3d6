"""Scripts that run inside FMUs.

They are package data, not importable modules of this package. The plant's imports its
physics under the unique name the FMU build gives it (see models/build.py), so that it
runs in any FMI master without this package installed; the ECU's and the bus's import
this package, which must be installed where they run.
"""
