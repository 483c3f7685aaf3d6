"""FMI 2.0: the master for an exported system (master), the slave base of the ECU and bus
FMUs (slave) and their scripts (fmus); the plant's script is models/fmu. Built by
fmu_setm.fmi.build, hosted by fmu_setm.fmi.host."""
