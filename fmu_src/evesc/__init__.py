"""evesc: electronic stability control of a four in-wheel-motor electric car.

The physics (``body``, ``tyre``, ``wheel`` dynamics in ``vehicle``, ``motor``,
``brake``, ``road``, ``esc``, ``driver``) imports only the standard library, so
the FMUs can carry it; numpy and scipy belong to the monolithic runner and the
analysis. Where a compiled build of the physics modules exists (``evesc.native``),
it is chosen here, before any of them is imported.
"""

from . import native as _native

__version__ = "0.1.0"

_native.activate(__path__)
