"""Where many runs execute: in this process, on local worker processes, or on a Dask cluster. The plumbing
of the procedures (sweeps, FMVSS 126), apart from what they compute.
"""
