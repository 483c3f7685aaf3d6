"""The nodes of the physical path, in signal order: sensors, ECU, actuator gateway, bus
monitor. Each takes frames one at a time (on_frame) and never blocks."""
