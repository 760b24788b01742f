"""``qpid verify``: every claim of a design re-derived with casadi and IPOPT.
"""
