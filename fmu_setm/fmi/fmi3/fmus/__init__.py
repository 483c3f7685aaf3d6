"""Slave modules of the FMI 3.0 ECU and LS-BUS bus FMUs (imported by the FMUs' model.py
stubs; this package must be installed where they run)."""
