"""Runtimes on the one fixed-step stepper: the in-process run, the split rig and its ECU
processes, the bench."""
