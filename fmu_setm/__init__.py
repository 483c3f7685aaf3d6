"""fmu-setm: switched event-triggered, state-constrained formation control of a vehicle
platoon, co-simulated with plant FMUs and ECUs on a CAN bus."""

from .api import compare, run
from .config import Scenario, load_scenario
from .cosim import simulate_system
from .export import export as export_system

__all__ = ["Scenario", "compare", "export_system", "load_scenario", "run", "simulate_system"]
__version__ = "0.1.0"
