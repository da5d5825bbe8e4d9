"""Physics-less twins of the three FMUs, for the master's own cost per FMU per step.

Each twin (null_slaves/) subclasses the real slave and replaces only its physics hook: same variables, value
references, parameters, FMI life cycle and per-step bookkeeping, so a co-simulation over the twins costs what
the master, fmpy's ctypes calls, pythonfmu's C++ wrapper and the slave base class cost, and nothing else.
They are saved under the real FMUs' file names, so `evesc.cosim.master.simulate(fmu_dir=...)` runs them unchanged.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

NULL_SLAVES = Path(__file__).resolve().parent / "null_slaves"
# Model name -> (twin slave script, twin class).
TWINS = {
    "EvVehicle": ("evesc_null_vehicle_slave.py", "NullEvVehicle"),
    "EscController": ("evesc_null_controller_slave.py", "NullEscController"),
    "Driver": ("evesc_null_driver_slave.py", "NullDriver"),
}


def build_null_fmus(dest: str | Path) -> dict[str, Path]:
    """Build the twins into `dest` as EvVehicle.fmu, EscController.fmu, Driver.fmu; returns name -> path."""
    from pythonfmu import FmuBuilder

    from evesc.fmi import build as fmu_build
    from evesc.fmi import provenance

    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    built = {}
    saved_path, saved_modules = list(sys.path), set(sys.modules)
    try:
        with tempfile.TemporaryDirectory(prefix="evesc-null-") as tmp:
            info = provenance.write_build_info(Path(tmp) / provenance.BUILD_INFO_FILE, provenance.physics_hash())
            for model, (script, class_name) in TWINS.items():
                real_script = fmu_build.slave_script(model)
                sys.path.insert(0, str(real_script.parent))   # the twin imports the real slave at build time
                out = Path(tmp) / model
                out.mkdir()
                # The real slave script goes along: inside the FMU the twin imports it from resources/.
                FmuBuilder.build_FMU(NULL_SLAVES / script, dest=out,
                                     project_files=[fmu_build.PACKAGE_DIR, info, real_script],
                                     **fmu_build.BUILD_OPTIONS)
                built[model] = (out / f"{class_name}.fmu").replace(dest / f"{model}.fmu")
    finally:
        sys.path[:] = saved_path
        for name in set(sys.modules) - saved_modules:
            if name.startswith("evesc_"):
                sys.modules.pop(name, None)   # a host loading the FMUs must import the bundled copies
    return built
