"""Software-in-the-loop: the generated firmware steps drive plants integrated in Python.

Holds the firmware on the host (``library``), the fleet (``agents``), the plants and the
navigation output (``plants``), the one sample loop and its synchronous bus (``loop``), the
bus routed through the ``[comms]`` link model (``links``) and the engine's continuous
reference (``reference``); may import network, lower, upper, sea, comms, solver (the engine,
for the reference only), learning (the knowledge file), the rest of export, scenario and the
base modules. Nothing imports it but export's users (deploy, benchmarks, tests).

Each agent is a :class:`FirmwareAgent`: its own compiled step (called through ctypes with
caller-provided work arrays, exactly as on the vehicle), its own internal state (χ̂, Â, Ŵ,
ξ) and its own plant, integrated by its own CVODES integrator over each sample period with
τ held. The only thing that passes between agents is the 48-number message each step
returns: through a synchronous bus (:func:`run_sil`) or through the link model
(:func:`run_sil_comms`). Every at-sea option and every link option composes with every
other in the one loop (:func:`~formlearn_sym.export.sil.loop.fleet_loop`).
"""

from ...upper.observer import leader_message_np
from .agents import FirmwareAgent, Fleet, boot_messages, build_fleet
from .library import CFunction, FirmwareLibrary
from .links import LinkBus, PacketCodec, run_sil_comms
from .loop import IdealBus, SilResult, fleet_loop, run_sil
from .plants import navigation_noise, plant_integrator, plant_params
from .reference import continuous_reference, network_initial_state, on_orbit_initial

__all__ = ["CFunction", "FirmwareLibrary", "FirmwareAgent", "Fleet", "build_fleet",
           "boot_messages", "plant_integrator", "plant_params", "navigation_noise",
           "SilResult", "IdealBus", "fleet_loop", "run_sil", "PacketCodec", "LinkBus",
           "run_sil_comms", "continuous_reference", "on_orbit_initial",
           "network_initial_state", "leader_message_np"]
