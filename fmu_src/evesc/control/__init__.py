"""The sampled blocks beside the plant: the ESC (reference model, control law, allocation, sideslip
observer), the driver (manoeuvres and speed control), and their sample instants.

Standard library only, so the FMUs can carry it; compiled with the physics (``evesc.native``).
"""

from .. import native as _native

_native.activate(__path__, "control")
