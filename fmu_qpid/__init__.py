"""fmu_qpid: the runtime of the implicit PID quadrotor controller.

Wang, Polyakov, Zheng, "Quadrotor stabilization under time and space
constraints using implicit PID controller", J. Franklin Inst. 359 (2022).
numpy only: this package never imports toolbox, cvxpy, casadi or control.
"""

__version__ = "0.1.0"
