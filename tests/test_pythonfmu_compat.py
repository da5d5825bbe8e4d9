"""The pythonfmu workarounds (evesc.fmi.pythonfmu_compat) answer the wrapper of the pythonfmu installed here.

Each workaround answers code of pythonfmu's C++ wrapper read in the releases the module records; a pythonfmu
outside them brings a wrapper nobody has read against the workarounds, so this fails, naming what to re-read."""

import inspect
from importlib import metadata

from evesc.fmi import pythonfmu_compat
from evesc.fmi.slave import EvescSlave


def test_the_installed_pythonfmu_is_one_the_workarounds_were_checked_against():
    installed = metadata.version("pythonfmu")
    to_recheck = "\n".join(f"  {name}: {pythonfmu_compat.WRAPPER} {upstream}"
                           for name, upstream in pythonfmu_compat.WORKAROUNDS.items())
    assert installed in pythonfmu_compat.CHECKED_VERSIONS, (
        f"pythonfmu {installed} is installed, but evesc.fmi.pythonfmu_compat was checked against pythonfmu "
        f"{', '.join(pythonfmu_compat.CHECKED_VERSIONS)} only. Re-read, in that release's wrapper, the code "
        f"each workaround answers; delete the ones it no longer needs, then add {installed} to "
        f"CHECKED_VERSIONS:\n{to_recheck}")


def test_every_workaround_names_its_versions_and_upstream_code():
    for name, upstream in pythonfmu_compat.WORKAROUNDS.items():
        doc = " ".join((inspect.getdoc(getattr(pythonfmu_compat, name)) or "").split())
        checked = f"pythonfmu {pythonfmu_compat.CHECKED_VERSIONS[0]}-{pythonfmu_compat.CHECKED_VERSIONS[-1]}"
        assert doc and upstream in doc and checked in doc, f"{name}: its docstring names {upstream} and {checked}"


def test_the_slaves_use_the_workarounds():
    assert type(EvescSlave) is pythonfmu_compat.SlaveClass
    assert EvescSlave._hosted_instances is pythonfmu_compat.HOSTED
