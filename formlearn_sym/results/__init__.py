"""What a user sees of a run: figures of merit, figures and the HTML report.

Holds metrics, plots and the report; may import export (the firmware's operation count),
learning, solver (results), network and comms (the sea's and the link's signals of a run),
sea, scenario and the base modules.
"""
