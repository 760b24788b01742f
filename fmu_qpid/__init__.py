"""fmu_qpid: the runtime of the implicit PID quadrotor controller.

Wang, Polyakov, Zheng, "Quadrotor stabilization under time and space
constraints using implicit PID controller", J. Franklin Inst. 359 (2022).
numpy only: this package never imports toolbox, cvxpy, casadi or control.
The one exception is ``pythonfmu_slave.py``, the PythonFMU entry point that
runs inside the controller FMU (it imports PythonFMU's base class, which the
FMU carries in its resources); nothing else imports it.
"""

__version__ = "0.1.0"
