"""The simulation engine: integrators, right-hand-side backends, compile cache, recorder.

Holds everything that integrates a network; may import network, scenario, upper, lower, comms
and the base modules.
"""
