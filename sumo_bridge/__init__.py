"""The co-simulation: libsumo session, external vehicles, tracker, history, observations, closed loop."""
