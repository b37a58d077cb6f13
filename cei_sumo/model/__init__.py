"""The CEI driver model: pure numpy/CasADi, never imports SUMO."""
