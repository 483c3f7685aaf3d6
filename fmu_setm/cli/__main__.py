from fmu_setm.cli import entry

entry()
