"""Procedures of many runs: co-simulation against the monolithic reference, the FMVSS 126 procedure,
parameter sweeps on Dask, and the demo.
"""
