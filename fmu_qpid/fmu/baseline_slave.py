"""Where the baseline's adapter used to live: it is now :data:`fmu_qpid.fmu.slave.BASELINE`,
an interface of the one :class:`fmu_qpid.fmu.slave.ControllerAdapter`; the factory is
:func:`fmu_qpid.fmu.slave.open_adapter`. These names stay importable from here for the
modules that still import them from this path.
"""

from fmu_qpid.fmu.slave import BASELINE, BASELINE_VARIABLES, baseline_variables, open_adapter, resources_kind

__all__ = ["BASELINE", "BASELINE_VARIABLES", "open_adapter", "baseline_variables", "resources_kind"]
