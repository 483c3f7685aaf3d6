"""The slave base of this package's ECU and bus FMUs: the never-raising base of
models.fmi_slave, plus the scenario the FMU was exported for, read from its resources,
with the copy of its SecOC key file that export put there."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from pythonfmu.default_experiment import DefaultExperiment

from models.fmi_slave import GuardedSlave

from ..scenario import parse_scenario
from .build import KEY_RESOURCE, KEY_RESOURCE_MODE, SCENARIO_RESOURCE


class ScenarioSlave(GuardedSlave):
    def _scenario_from_resources(self):
        """The scenario the FMU was exported for, from its resources; sets the default
        experiment to the scenario's."""
        text = (Path(self.resources) / SCENARIO_RESOURCE).read_text(encoding="utf-8")
        sc = parse_scenario(text, SCENARIO_RESOURCE)
        self.default_experiment = DefaultExperiment(start_time=0.0, stop_time=sc.duration_s,
                                                    step_size=sc.step_s)
        return sc

    def _with_bundled_keys(self, sc):
        """(sc, problem): sc with [security].key_file at the copy in this FMU's resources
        (KEY_RESOURCE), so the keys never depend on the master's working directory; a
        problem line when the scenario names a key file the FMU does not carry. A
        scenario without a key file (keys derived from its seed, or no SecOC) is as it is."""
        sec = sc.security
        if sec.mode != "secoc" or not str(sec.key_file):
            return sc, None
        bundled = Path(self.resources) / KEY_RESOURCE
        if not bundled.is_file():
            return sc, (f"scenario: security.key_file: the FMU carries no key file in its resources "
                        f"({KEY_RESOURCE}); export the scenario again with its key file in place")
        try:
            # a master's unzip (zipfile, fmpy) drops the mode the FMU's zip records for it
            os.chmod(bundled, KEY_RESOURCE_MODE)
        except OSError:
            pass   # a read-only extraction: its folder's own permissions are what protects it
        return dataclasses.replace(sc, security=dataclasses.replace(sec, key_file=str(bundled))), None
