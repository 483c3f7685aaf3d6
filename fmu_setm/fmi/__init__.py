"""FMI, in twin rooms: fmi2/ (the FMI 2.0 master, the ECU and bus slaves) and fmi3/ (the FMI
3.0 slave base, build, master and container), lsbus/ (FMI-LS-BUS terminals), and beside
them what both share: the one builder (build), the FMU host (host), the shims (shim/), the
exported system (system, ssp, export) and its cross-checks (crosscheck)."""
