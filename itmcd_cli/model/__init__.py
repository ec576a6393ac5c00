"""The math: task models as frozen data, demos as arrays, the FSA, the inference kernels, STARHMM and EM.

Nothing here reads or writes files (``itmcd_cli.io`` does): an architecture test keeps it so.
"""
