"""Design: the spec file, the claims a design makes, the built-in designs, the classical
baselines and the LMIs of Eq. (29) (:mod:`.lmi`).
"""
