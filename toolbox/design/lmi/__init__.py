"""The LMIs of Eq. (29): certification and synthesis on two routes (direct Clarabel/SCS,
and cvxpy).
"""
