"""toolbox: design-time tools of fmu-qpid (LMI certification and synthesis,
simulation, Section 7 reproduction, plots and the ``qpid`` CLI)."""
