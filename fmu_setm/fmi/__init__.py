"""FMI: the FMU host, the FMU builder, the ECU and CAN bus FMUs, the exported system
(SSP/OSP), its cross-checks, and a master for it."""
