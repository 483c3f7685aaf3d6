"""FMI-LS-BUS 1.0 (CAN) of the FMI 3.0 FMUs: an ECU's network terminal (terminal) and the
bus simulation's terminals (bus)."""
