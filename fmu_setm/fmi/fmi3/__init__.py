"""FMI 3.0: the Python side of the shim (slave), the FMU build on the shared builder
(build), the master for `export --fmi 3` (master), the FMU container (container) and the
ECU and bus scripts (fmus)."""
