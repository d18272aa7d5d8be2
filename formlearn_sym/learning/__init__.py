"""The paper's learning (24) and experience (27) phases, and the knowledge they store.

Holds the phases and the knowledge file ``weights.npz``; may import scenario, network, solver,
upper, lower and the base modules.
"""
