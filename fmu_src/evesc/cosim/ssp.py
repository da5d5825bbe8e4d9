"""`evesc ssp`: the scenario's closed loop as an SSP 1.0 archive for other FMI tools.

SystemStructure.ssd at the root, the three FMUs under resources/, connections
from the variable names, the scenario's parameter values bound inline to each
component, the default experiment and the Open Simulation Platform's
``osp:FixedStepAlgorithm`` annotation with the communication step.

Readers checked: ``fmpy.ssp.ssd.read_ssd`` (XSD-validated) and libcosim 0.0.6's ssp_parser, which matches
element names with their literal prefixes (``ssd:``, ``ssc:``, ``ssv:``, ``osp:``), reads inline
ParameterBindings, takes the step from the annotation and unpacks a file ending in ``.ssp`` itself.
``run_with_libcosim`` runs an exported system there (libcosimpy, imported only when called).
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from ..fmi.on_demand import fmus
from ..support.outputs import check_target, replacing
from .scenario import Scenario
from .system import CONNECTIONS, FMUS, parameter_values

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
for prefix, uri in NS.items():
    ET.register_namespace(prefix, uri)

def _q(prefix: str, tag: str) -> str:
    return f"{{{NS[prefix]}}}{tag}"


def _value_element(value) -> tuple[str, dict[str, str]]:
    if isinstance(value, bool):
        return "Boolean", {"value": "true" if value else "false"}
    if isinstance(value, int):
        return "Integer", {"value": str(value)}
    if isinstance(value, float):
        return "Real", {"value": repr(value)}
    return "String", {"value": str(value)}


def system_structure(scn: Scenario) -> ET.ElementTree:
    """The SystemStructure.ssd document of the scenario."""
    root = ET.Element(_q("ssd", "SystemStructureDescription"), {"version": "1.0", "name": f"evesc_{scn.name}"})
    system = ET.SubElement(root, _q("ssd", "System"), {"name": scn.name, "description": scn.description[:200]})
    elements = ET.SubElement(system, _q("ssd", "Elements"))
    params = parameter_values(scn)
    for fmu in FMUS:
        name, inputs, outputs = fmu.name, fmu.inputs, fmu.outputs
        comp = ET.SubElement(elements, _q("ssd", "Component"),
                             {"name": name, "type": "application/x-fmu-sharedlibrary",
                              "source": f"resources/{name}.fmu"})
        connectors = ET.SubElement(comp, _q("ssd", "Connectors"))
        for kind, names in (("input", inputs), ("output", outputs)):
            for var in names:
                c = ET.SubElement(connectors, _q("ssd", "Connector"), {"name": var, "kind": kind})
                ET.SubElement(c, _q("ssc", "Real"))
        bindings = ET.SubElement(comp, _q("ssd", "ParameterBindings"))
        binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
        values = ET.SubElement(binding, _q("ssd", "ParameterValues"))
        pset = ET.SubElement(values, _q("ssv", "ParameterSet"), {"version": "1.0", "name": f"{name}_parameters"})
        plist = ET.SubElement(pset, _q("ssv", "Parameters"))
        for pname, value in params[name].items():
            p = ET.SubElement(plist, _q("ssv", "Parameter"), {"name": pname})
            tag, attrs = _value_element(value)
            ET.SubElement(p, _q("ssv", tag), attrs)
    connections = ET.SubElement(system, _q("ssd", "Connections"))
    for c in CONNECTIONS:
        ET.SubElement(connections, _q("ssd", "Connection"),
                      {"startElement": c.source, "startConnector": c.name, "endElement": c.target,
                       "endConnector": c.name})
    experiment = ET.SubElement(root, _q("ssd", "DefaultExperiment"),
                               {"startTime": "0.0", "stopTime": repr(float(scn.duration))})
    annotations = ET.SubElement(experiment, _q("ssd", "Annotations"))
    annotation = ET.SubElement(annotations, _q("ssc", "Annotation"), {"type": "com.opensimulationplatform"})
    algorithm = ET.SubElement(annotation, _q("osp", "Algorithm"))
    ET.SubElement(algorithm, _q("osp", "FixedStepAlgorithm"), {"baseStepSize": repr(float(scn.cosim.step))})
    ET.indent(root)
    return ET.ElementTree(root)


def export_ssp(scn: Scenario, out: Path, fmu_dir=None) -> Path:
    """Write the .ssp archive (FMUs as built; build them first with `evesc build`)."""
    out = Path(out)
    paths = fmus(fmu_dir)
    for path in paths.values():
        if not path.exists():
            raise FileNotFoundError(f"{path}: FMU not found; build the FMUs with `evesc build`")
    check_target(out)   # before any work: a directory, a device or a symlink is never replaced
    ssd = ET.tostring(system_structure(scn).getroot(), encoding="utf-8", xml_declaration=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    with replacing(out, binary=True) as handle, zipfile.ZipFile(handle, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("SystemStructure.ssd", ssd)
        for name, path in paths.items():
            archive.write(path, f"resources/{name}.fmu")
    return out


# --------------------------------------------------------------------------- reading an exported system back

def _ssd_root(ssp_path) -> ET.Element:
    """The SystemStructure.ssd of an .ssp archive, an unpacked folder or the .ssd file itself."""
    path = Path(ssp_path)
    if path.is_dir():
        return ET.parse(path / "SystemStructure.ssd").getroot()
    if zipfile.is_zipfile(path):
        with zipfile.ZipFile(path) as archive:
            return ET.fromstring(archive.read("SystemStructure.ssd"))
    return ET.parse(path).getroot()


def read_experiment(ssp_path) -> dict[str, float | None]:
    """startTime, stopTime and the OSP baseStepSize (None where absent) of an .ssd."""
    experiment = _ssd_root(ssp_path).find("ssd:DefaultExperiment", NS)
    if experiment is None:
        return {"start_time": 0.0, "stop_time": None, "step_size": None}
    step = experiment.find("ssd:Annotations/ssc:Annotation/osp:Algorithm/osp:FixedStepAlgorithm", NS)
    stop = experiment.get("stopTime")
    return {"start_time": float(experiment.get("startTime", 0.0)),
            "stop_time": None if stop is None else float(stop),
            "step_size": None if step is None else float(step.get("baseStepSize"))}


def read_parameter_bindings(ssp_path) -> dict[str, dict[str, object]]:
    """The inline parameter values of each component, typed as in the .ssd (Real, Integer, Boolean, String)."""
    converters = {"Real": float, "Integer": int, "Boolean": lambda v: v in ("true", "1"), "String": str}
    values: dict[str, dict[str, object]] = {}
    for comp in _ssd_root(ssp_path).iterfind("ssd:System/ssd:Elements/ssd:Component", NS):
        own = values.setdefault(comp.get("name"), {})
        for param in comp.iterfind("ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/"
                                   "ssv:ParameterSet/ssv:Parameters/ssv:Parameter", NS):
            typed = next(iter(param))
            kind = typed.tag.rpartition("}")[2]
            own[param.get("name")] = converters[kind](typed.get("value"))
    return values


class LibcosimRun(dict):
    """A libcosim run: ``"time"`` (s) and one numpy array per observed variable, on the communication grid.

    Attributes: ``wall_time_s`` (libcosim's simulate_until alone), ``step_size`` (s, as libcosim stepped),
    ``parameters`` (each component's parameter values as read back from the instances after the run).
    """

    wall_time_s: float = float("nan")
    step_size: float = float("nan")
    parameters: dict[str, dict[str, object]]


_LOG_LEVELS = ("trace", "debug", "info", "warning", "error", "fatal")


def check_ssp_fmu_hashes(ssp_path) -> None:
    """Raise StaleFmuError unless every FMU the .ssd names was built from the installed physics sources.

    A pythonfmu FMU hosted in this process runs the host's ``evesc`` if one is imported (docs/fmi_notes.md), so a stale
    FMU would silently run other code, as under evesc's own master (which checks the same hash).
    """
    import shutil
    import tempfile

    from ..fmi.provenance import check_fmu_hash, physics_hash

    path = Path(ssp_path)
    installed = physics_hash()
    sources = [c.get("source") for c in _ssd_root(path).iterfind("ssd:System/ssd:Elements/ssd:Component", NS)]
    folder = path if path.is_dir() else path.parent
    if zipfile.is_zipfile(path):
        tmp = Path(tempfile.mkdtemp(prefix="evesc-ssp-"))
        try:
            with zipfile.ZipFile(path) as archive:
                for source in sources:
                    check_fmu_hash(archive.extract(source, tmp), installed)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    else:
        for source in sources:
            check_fmu_hash(folder / source, installed)


def run_with_libcosim(ssp_path, duration: float | None = None, variables=None, step_size: float | None = None,
                      check_parameters: bool = True, check_hash: bool = True,
                      log_level: str = "warning") -> LibcosimRun:
    """Run an exported system (``.ssp`` archive, unpacked folder or ``.ssd``) in libcosim (Open Simulation Platform).

    libcosim reads the .ssd itself: components, connections, the inline parameter bindings and the
    ``osp:FixedStepAlgorithm`` step (``step_size`` in s overrides it). Its algorithm is fixed-step Jacobi with an
    iterated initial exchange in initialization mode, i.e. the same semantics as ``evesc run --coupling jacobi``.
    Communication points are integer nanoseconds; ``time`` is ``ns / 1e9``.

    ``variables``: output names to record (names are unique across the FMUs); default: every output of every
    component. ``duration``: default the DefaultExperiment's stopTime. With ``check_parameters`` the parameter
    values are read back from the instances and compared with the .ssd's bindings (libcosim only logs a warning
    when it cannot apply a binding): any difference raises RuntimeError. With ``check_hash`` FMUs built from
    other physics sources than the installed package are refused (StaleFmuError), as by evesc's master.
    """
    import ctypes
    import time as wallclock

    import numpy as np
    try:
        from libcosimpy._internal import get_last_error_message, libcosimc
        from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType
        from libcosimpy.CosimExecution import CosimExecution
        from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
        from libcosimpy.CosimObserver import CosimObserver
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("run_with_libcosim needs libcosimpy (pip install libcosimpy)") from exc

    if log_level not in _LOG_LEVELS:
        raise ValueError(f"log_level must be one of {_LOG_LEVELS}, got {log_level!r}")
    log_output_level(CosimLogLevel[log_level.upper()])
    ssp_path = Path(ssp_path)
    if not ssp_path.exists():
        raise FileNotFoundError(f"{ssp_path}: no such SSP file or folder")
    if check_hash:
        check_ssp_fmu_hashes(ssp_path)
    experiment = read_experiment(ssp_path)
    duration = experiment["stop_time"] if duration is None else float(duration)
    if duration is None or not duration > 0.0:
        raise ValueError(f"{ssp_path}: no positive duration (pass duration= or set DefaultExperiment stopTime)")
    h = experiment["step_size"] if step_size is None else float(step_size)
    if h is None or not h > 0.0:
        raise ValueError(f"{ssp_path}: no step size (pass step_size= or add the osp:FixedStepAlgorithm annotation)")
    h_ns = int(round(h * 1e9))
    n_steps = int(round(duration / h))
    if abs(n_steps * h - duration) > 1e-9 * max(1.0, duration):
        raise ValueError(f"duration {duration} s is not a whole number of steps H = {h} s")

    try:
        # libcosim unpacks a file ending in .ssp itself; a folder must hold SystemStructure.ssd.
        execution = (CosimExecution.from_ssp_file(str(ssp_path)) if step_size is None
                     else CosimExecution.from_ssp_file(str(ssp_path), step_size=h_ns))
    except AssertionError:
        raise RuntimeError(f"libcosim cannot load {ssp_path} (an archive must end in .ssp): "
                           f"{get_last_error_message()}") from None
    slaves = {info.name.decode(): info.index for info in execution.slave_infos()}
    outputs: dict[str, tuple[int, int]] = {}
    params: dict[str, list] = {name: [] for name in slaves}
    for name, index in slaves.items():
        for var in execution.slave_variables(index):
            var_name = var.name.decode()
            if var.causality == CosimVariableCausality.OUTPUT.value and var.type == CosimVariableType.REAL.value:
                if var_name in outputs:
                    raise RuntimeError(f"output {var_name!r} exists in two components: name it per component")
                outputs[var_name] = (index, var.reference)
            elif var.causality == CosimVariableCausality.PARAMETER.value:
                params[name].append((var_name, var.type, var.reference))
    names = list(outputs) if variables is None else list(variables)
    unknown = [n for n in names if n not in outputs]
    if unknown:
        raise KeyError(f"no Real output named {unknown} in {ssp_path}")

    series = CosimObserver.create_time_series(buffer_size=n_steps + 16)
    execution.add_observer(series)
    for n in names:
        if not series.start_time_series(*outputs[n], CosimVariableType.REAL):
            raise RuntimeError(f"libcosim: cannot observe {n}: {get_last_error_message()}")
    last = CosimObserver.create_last_value()
    execution.add_observer(last)

    start = wallclock.perf_counter()
    ok = execution.simulate_until(target_time=n_steps * h_ns)
    wall = wallclock.perf_counter() - start
    if not ok:
        raise RuntimeError(f"libcosim failed before t = {duration} s: {get_last_error_message()}")

    # libcosimpy 0.0.6 trims its sample arrays by the number of zero step numbers, which drops the last sample
    # whenever step 0 (the initial values) is included; call libcosimc directly and use the count it returns.
    get_samples = libcosimc()["cosim_observer_slave_get_real_samples"]   # a fresh function object: own argtypes
    get_samples.restype = ctypes.c_int64
    get_samples.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint32, ctypes.c_int64, ctypes.c_size_t,
                            ctypes.POINTER(ctypes.c_double), ctypes.POINTER(ctypes.c_int64),
                            ctypes.POINTER(ctypes.c_int64)]
    observer = ctypes.cast(series.ptr(), ctypes.c_void_p)
    count = n_steps + 1
    run = LibcosimRun()
    time_points = None
    for n in names:
        values, steps, times = (ctypes.c_double * count)(), (ctypes.c_int64 * count)(), (ctypes.c_int64 * count)()
        got = get_samples(observer, *outputs[n], 0, count, values, steps, times)
        if got != count:
            raise RuntimeError(f"libcosim returned {got} samples of {n}, expected {count}: {get_last_error_message()}")
        stamps = np.frombuffer(times, dtype=np.int64).copy()
        if time_points is None:
            time_points = stamps
            expected = np.arange(count, dtype=np.int64) * h_ns
            if not np.array_equal(stamps, expected):
                raise RuntimeError(f"libcosim's communication points are not k * {h_ns} ns (its step: "
                                   f"{np.diff(stamps[:2])} ns); pass step_size explicitly")
        run[n] = np.frombuffer(values, dtype=np.float64).copy()
    run = LibcosimRun({"time": time_points / 1e9, **run})
    run.wall_time_s, run.step_size = wall, h_ns / 1e9

    readers = {CosimVariableType.REAL.value: last.last_real_values,
               CosimVariableType.BOOLEAN.value: last.last_boolean_values,
               CosimVariableType.STRING.value: last.last_string_values,
               CosimVariableType.INTEGER.value: last.last_integer_values}
    run.parameters = {}
    for comp, entries in params.items():
        values = run.parameters.setdefault(comp, {})
        for kind in readers:
            group = [(n, ref) for n, t, ref in entries if t == kind]
            if group:
                read = readers[kind](slaves[comp], [ref for _, ref in group])
                for (n, _), v in zip(group, read):
                    values[n] = v.decode() if isinstance(v, bytes) else v
    if check_parameters:
        wrong = []
        for comp, bound in read_parameter_bindings(ssp_path).items():
            for n, want in bound.items():
                got = run.parameters.get(comp, {}).get(n, "<missing>")
                if got != want:
                    wrong.append(f"{comp}.{n}: bound {want!r}, instance has {got!r}")
        if wrong:
            raise RuntimeError("libcosim did not apply the SSP parameter bindings:\n  " + "\n  ".join(wrong))
    return run
