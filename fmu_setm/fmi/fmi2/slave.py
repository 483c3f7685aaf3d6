"""The slave base of this package's ECU and bus FMUs: the never-raising base of
models.fmi_slave, plus the scenario the FMU was exported for, read from its resources,
with the copy of its SecOC key file that export put there."""

from __future__ import annotations

from pathlib import Path

from ...models.fmi_slave import DefaultExperiment, GuardedSlave

from ...scenario import parse_scenario
from ..build import KEY_RESOURCE, SCENARIO_RESOURCE, with_bundled_keys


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
        """(sc, problem): build.with_bundled_keys with this FMU's resources' key file."""
        return with_bundled_keys(sc, Path(self.resources) / KEY_RESOURCE)
