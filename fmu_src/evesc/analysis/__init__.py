"""What a run shows: the standard tests' criteria and metrics, plots and reports.
"""
