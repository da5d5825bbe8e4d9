"""evesc: electronic stability control of a four in-wheel-motor electric car.

The physics (``body``, ``tyre``, ``wheel`` dynamics in ``vehicle``, ``motor``,
``brake``, ``road``, ``esc``, ``driver``) imports only the standard library, so
the FMUs can carry it; numpy and scipy belong to the monolithic runner and the
analysis.
"""

__version__ = "0.1.0"
