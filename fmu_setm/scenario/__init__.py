"""Scenarios: the dataclasses of the TOML file, loading, the built-in scenarios, and
what a scenario means for the runtime (derive)."""

from .derive import (build_law, build_laws, initial_position, initial_velocity,
                     neighbour_slots, neighbours_of, plant_start_values, reference_profile, slot_count,
                     trigger_config)
from .load import BUILTIN, builtin_path, load_scenario, parse_scenario, scenario_text, with_trigger_mode
from .model import Scenario

__all__ = ["BUILTIN", "Scenario", "build_law", "build_laws", "builtin_path",
           "initial_position", "initial_velocity", "load_scenario", "neighbour_slots", "neighbours_of",
           "parse_scenario", "plant_start_values", "reference_profile", "scenario_text", "slot_count",
           "trigger_config", "with_trigger_mode"]
