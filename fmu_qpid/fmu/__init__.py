"""The controller inside an FMU: the adapter from FMI variables to the controller protocol
(implicit and baseline interfaces) and PythonFMU's entry point.
"""
