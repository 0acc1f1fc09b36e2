"""The closed loop as standard FMI components (docs/design.md §8).

- :mod:`fmi_system.runtime`: what the exported FMUs compute (controller, disturbance), no FMI;
- :mod:`fmi_system.slaves`: the pythonfmu slaves packed into those FMUs;
- :mod:`fmi_system.export`: builds the controller FMU, the disturbance FMU and the SSP archive;
- :mod:`fmi_system.ssp`: reads and checks an SSP archive;
- :mod:`fmi_system.libcosim_master`: runs an SSP archive in libcosim, an FMI master this project
  did not write.
"""
