"""The FMI cluster (optional dependencies: fmpy, pythonfmu, pymoca): the controller FMU
builder (:mod:`.controller_fmu`), the plant FMU builder (:mod:`.plant_fmu`), the
co-simulation master (:mod:`.cosim`) and the C sources every compiled FMU shares
(``c/``)."""
