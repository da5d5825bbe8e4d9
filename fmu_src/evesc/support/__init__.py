"""Process-level support: Ctrl-C and SIGTERM deferred while FMUs live, output files that are never
half written or mixed.
"""
