"""The co-simulation master: ``qpid cosim`` couples a controller (an FMU, or a design
in-process) to a plant FMU at fixed communication steps.

- :mod:`.map`: the map file (reading it, completing it by name, checking the wiring,
  types, setpoints and parameters against the components);
- :mod:`.components`: the components (an FMU through fmpy, the controller in-process,
  an FMU described without loading it);
- :mod:`.master`: the fixed-step loop :func:`~toolbox.fmi.cosim.master.cosimulate`
  (its timing rule) and the C host's configuration;
- :mod:`.errors`: :class:`~toolbox.fmi.cosim.errors.CosimError` and
  :class:`~toolbox.fmi.cosim.errors.CosimSetupError`.

``from toolbox.fmi.cosim import cosimulate`` (and the other names below) reaches them.
"""

from toolbox.fmi.cosim.errors import CosimError, CosimSetupError
from toolbox.fmi.cosim.map import (
    SETPOINT_BOUNDS,
    Connection,
    CosimMap,
    check_wiring,
    default_map,
    section7_map,
)
from toolbox.fmi.cosim.components import (
    AdapterComponent,
    Component,
    DescribedFMU,
    FMUComponent,
    Var,
    open_controller,
)
from toolbox.fmi.cosim.master import COUPLINGS, cosimulate, write_host_config

__all__ = ["cosimulate", "write_host_config", "COUPLINGS", "CosimError", "CosimSetupError",
           "CosimMap", "Connection", "section7_map", "default_map", "check_wiring",
           "SETPOINT_BOUNDS", "Component", "Var", "FMUComponent", "AdapterComponent",
           "DescribedFMU", "open_controller"]
