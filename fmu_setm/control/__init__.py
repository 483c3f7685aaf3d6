"""The control method of the paper: the constraint map, the RBF network, the adaptive
backstepping law and the event-triggering rules. Pure computation: no bus, no FMI."""
