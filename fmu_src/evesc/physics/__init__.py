"""The plant: planar body and loads, Dugoff tyres, in-wheel motors, friction brakes, road, the vehicle's
equations and their Dormand-Prince integrator, and the frozen parameter records.

Standard library only, so the FMUs can carry it. Where a compiled build of these modules exists
(``evesc.native``), it is chosen here, before any of them is imported.
"""

from .. import native as _native

_native.activate(__path__, "physics")
