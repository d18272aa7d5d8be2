"""Imperfect communication for the distributed observer: links, events, topologies, stability.

Holds the link model, message formats, event schedules and the sampled-observer stability
check; may import upper and the base modules.

* :mod:`~formlearn_sym.comms.link` — the link model (periods, TDMA, delay, loss, overrides).
* :mod:`~formlearn_sym.comms.quantize` — message formats, sizes and the bit-rate table.
* :mod:`~formlearn_sym.comms.topology` — switching digraphs, Assumption 2 per mode, joint
  connectivity.
* :mod:`~formlearn_sym.comms.schedule` — the seeded event list of a run and the receivers'
  buffers.
* :mod:`~formlearn_sym.comms.stability` — the sampled-observer check of ``formlearn check``,
  built from :mod:`~formlearn_sym.comms.error_map` (the exact period map of the sampled,
  delayed observer error and its spectral radius), :mod:`~formlearn_sym.comms.boundaries`
  (the largest stable period and delay), :mod:`~formlearn_sym.comms.cycle_maps` (TDMA frames,
  switching cycles) and :mod:`~formlearn_sym.comms.decay` (a CVODES cross-check).
"""

from .link import (BernoulliLoss, GilbertElliottLoss, LinkModel, LinkOverride, LinkSettings,
                   LossModel, TdmaSettings)
from .quantize import (FORMATS, HEADER_BYTES, BitRateTable, MessageRanges, Packet, QuantSettings,
                       bitrate_table, decode, encode, error_bound, message_bytes, quantize)
from .schedule import (DELIVERED, LOST, OUTAGE, EventChunk, EventSchedule, Outage, OutageSettings,
                       ReceiverBuffers)
from .stability import (Boundary, ErrorJacobian, FrameMap, PeriodMap, RadiusGrid,
                        SampledObserverReport, SamplingSettings, SimulatedDecay, SwitchingReport,
                        check_sampled_observer, error_jacobian, largest_stable_delay,
                        largest_stable_period, period_map, radius_grid,
                        sampled_observer_error_function, sampled_observer_error_jacobian_function,
                        simulate_sampled_error, spectral_radius, switching_map, tdma_frame_map)
from .topology import (ConnectivityReport, Mode, TopologySchedule, connectivity_report,
                       union_graph)

__all__ = [
    "BernoulliLoss", "GilbertElliottLoss", "LinkModel", "LinkOverride", "LinkSettings",
    "LossModel", "TdmaSettings",
    "FORMATS", "HEADER_BYTES", "BitRateTable", "MessageRanges", "Packet", "QuantSettings",
    "bitrate_table", "decode", "encode", "error_bound", "message_bytes", "quantize",
    "DELIVERED", "LOST", "OUTAGE", "EventChunk", "EventSchedule", "Outage", "OutageSettings",
    "ReceiverBuffers",
    "Boundary", "ErrorJacobian", "FrameMap", "PeriodMap", "RadiusGrid", "SampledObserverReport",
    "SamplingSettings", "SimulatedDecay", "SwitchingReport", "check_sampled_observer",
    "error_jacobian", "largest_stable_delay", "largest_stable_period", "period_map", "radius_grid",
    "sampled_observer_error_function", "sampled_observer_error_jacobian_function",
    "simulate_sampled_error", "spectral_radius", "switching_map", "tdma_frame_map",
    "ConnectivityReport", "Mode", "TopologySchedule", "connectivity_report", "union_graph",
]
