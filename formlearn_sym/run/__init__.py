"""The main job: learn → store → reuse into an output folder that nothing can corrupt.

Holds the pipeline (its output folder is :mod:`formlearn_sym.outdir`); may import results,
check (the report shows the check of the scenario), export, learning, network, solver, comms,
scenario and the base modules.
"""
