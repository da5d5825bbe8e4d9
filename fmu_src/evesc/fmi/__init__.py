"""The FMI 2.0 side: the slave base class the three thin FMU scripts derive from, the table of exchanged
signals, the FMUs' build (and their C loader) and their provenance hash.

An FMU's doStep (stepping.py and the models' step hooks, model_steps.py) is compiled with the physics
(``evesc.native``): chosen here, before either is imported.
"""

from .. import native as _native

_native.activate(__path__, "fmi")
