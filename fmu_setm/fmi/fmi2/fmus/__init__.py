"""Scripts that run inside the ECU and CAN bus FMUs (package data, built by fmi.build;
they import this package, which must be installed where they run)."""
