"""Studies: Section 7's reproduction, the digital study, the comparison with classical
designs, Monte Carlo campaigns, figures and reports.
"""
