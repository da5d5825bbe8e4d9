"""Running a scenario: the scenario files, the system table, evesc's fmpy master (component, couplings,
observers), the monolithic reference, the SSP export and the remote ECU.
"""
