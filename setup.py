"""The wheel carries the repository files an installed evesc needs and its package folder does not hold: the
three slave scripts (its FMUs are built from them) and the scenario library. They stay where they are in the
repository; the build copies them into the package's _repository/ folder, in the same layout, which
evesc.fmi.build looks in when there is no checkout. Everything else is in pyproject.toml."""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
# (repository folder, file pattern); fmi/build.py MODELS names the same slave scripts.
CARRIED = (("vehicle_fmu", "evesc_vehicle_slave.py"), ("controller_fmu", "evesc_controller_slave.py"),
           ("driver_fmu", "evesc_driver_slave.py"), ("scenarios", "*.toml"))
BUNDLE = ("evesc", "_repository")


class BuildPyWithRepositoryFiles(build_py):
    """build_py, then the CARRIED files into build_lib/evesc/_repository (not for an editable install, which
    runs from the checkout and finds them there)."""

    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        target = Path(self.build_lib).joinpath(*BUNDLE)
        shutil.rmtree(target, ignore_errors=True)   # a file removed from the repository leaves no stale copy
        for folder, pattern in CARRIED:
            sources = sorted((ROOT / folder).glob(pattern))
            if not sources:
                raise SystemExit(f"setup.py: no {folder}/{pattern} in {ROOT}: the wheel would lack them")
            self.mkpath(str(target / folder))
            for source in sources:
                self.copy_file(str(source), str(target / folder / source.name))


setup(cmdclass={"build_py": BuildPyWithRepositoryFiles})
