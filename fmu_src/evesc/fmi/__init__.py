"""The FMI 2.0 side: the slave base class the three thin FMU scripts derive from, the table of exchanged
signals, the FMUs' build (and their C loader) and their provenance hash.
"""
