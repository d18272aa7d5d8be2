"""Deployment of the generated firmware: FMI co-simulation units and the fleet as processes.

Holds the FMI units, their co-simulation and the fleet's processes; may import export, comms,
upper, scenario and the base modules; only the CLI imports it.

* :mod:`~formlearn_sym.deploy.fmi_model`, :mod:`~formlearn_sym.deploy.fmu_render`,
  :mod:`~formlearn_sym.deploy.fmu`: ``formlearn codegen ... --fmu``, one FMI 2.0 (and 3.0)
  co-simulation unit per agent and per plant;
* :mod:`~formlearn_sym.deploy.cosim`: a co-simulation master (fmpy) for those units, the
  check against :func:`~formlearn_sym.export.sil.run_sil`;
* :mod:`~formlearn_sym.deploy.pil` (and ``pil_build``, ``pil_trace``, ``pil_cli``):
  ``formlearn pil``, one agent's firmware step on an emulated Cortex-M (QEMU) against the
  host build;
* :mod:`~formlearn_sym.deploy.transport`, :mod:`~formlearn_sym.deploy.nodes`,
  :mod:`~formlearn_sym.deploy.fleet`: ``formlearn fleet``, one process per agent and one for
  the plants and the leader, exchanging the wire-format packets over Eclipse Zenoh (or an
  in-process transport).

fmpy and eclipse-zenoh (the ``deploy`` extra) are imported only when a command needs them.
"""

__all__: list[str] = []
