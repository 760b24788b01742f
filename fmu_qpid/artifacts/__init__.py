"""The files a user writes or the toolbox hands over: the design artifact
(``qpid.design/1``), the re-check of its certificate, and the strict validation of every
value a user writes.
"""
