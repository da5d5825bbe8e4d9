"""The physics hash covers exactly what an FMU runs: no module an FMU imports can change unnoticed, and
editing the host side (command line, master, analysis) does not make the FMUs stale."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

from evesc.fmi import provenance

REPOSITORY = Path(__file__).resolve().parents[1]

IMPORTS = """
import importlib.util, json, sys
for path in sys.argv[1:]:
    spec = importlib.util.spec_from_file_location("slave_" + str(len(sys.modules)), path)
    spec.loader.exec_module(importlib.util.module_from_spec(spec))
print(json.dumps(sorted(n for n in sys.modules if n == "evesc" or n.startswith("evesc."))))
"""


def test_the_hashed_modules_are_the_ones_the_slave_scripts_import():
    scripts = [str(REPOSITORY / folder / script) for folder, script in
               (("vehicle_fmu", "evesc_vehicle_slave.py"), ("controller_fmu", "evesc_controller_slave.py"),
                ("driver_fmu", "evesc_driver_slave.py"))]
    out = subprocess.run([sys.executable, "-c", IMPORTS, *scripts], capture_output=True, text=True, check=True)
    imported = set()
    for name in json.loads(out.stdout.strip().splitlines()[-1]):
        stem = "/".join(name.split(".")[1:])   # evesc.fmi.slave -> fmi/slave
        is_package = (provenance.PACKAGE_DIR / stem / "__init__.py").exists()
        imported.add(f"{stem}/__init__" if stem and is_package else stem or "__init__")
    assert imported == set(provenance.FMU_MODULES)


def test_a_host_module_edit_keeps_the_hash_a_physics_edit_changes_it(tmp_path):
    copy = tmp_path / "evesc"
    shutil.copytree(provenance.PACKAGE_DIR, copy, ignore=shutil.ignore_patterns("__pycache__"))
    before = provenance.physics_hash(copy)
    assert before == provenance.physics_hash()
    for host_module in ("cosim/master.py", "procedures/sweep.py", "cosim/can_ecu.py", "cli.py"):
        with open(copy / host_module, "a", encoding="utf-8") as handle:
            handle.write("\n# edited\n")
    assert provenance.physics_hash(copy) == before
    with open(copy / "physics" / "tyre.py", "a", encoding="utf-8") as handle:
        handle.write("\n# edited\n")
    assert provenance.physics_hash(copy) != before
