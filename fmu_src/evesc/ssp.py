"""`evesc ssp`: the scenario's closed loop as an SSP 1.0 archive for other FMI tools.

SystemStructure.ssd at the root, the three FMUs under resources/, connections
from the variable names, the scenario's parameter values bound inline to each
component, the default experiment and the Open Simulation Platform's
``osp:FixedStepAlgorithm`` annotation with the communication step.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

from . import driver as driver_model, esc as esc_model, vehicle
from .master import FMU_NAMES, default_fmu_paths, parameter_values
from .scenario import Scenario

NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}
for prefix, uri in NS.items():
    ET.register_namespace(prefix, uri)

IO = {"EvVehicle": (vehicle.INPUT_NAMES, vehicle.SIGNAL_NAMES),
      "Driver": (driver_model.INPUT_NAMES, driver_model.OUTPUT_NAMES),
      "EscController": (esc_model.INPUT_NAMES, esc_model.OUTPUT_NAMES)}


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
    producers = {}
    for name in FMU_NAMES:
        inputs, outputs = IO[name]
        comp = ET.SubElement(elements, _q("ssd", "Component"),
                             {"name": name, "type": "application/x-fmu-sharedlibrary",
                              "source": f"resources/{name}.fmu"})
        connectors = ET.SubElement(comp, _q("ssd", "Connectors"))
        for kind, names in (("input", inputs), ("output", outputs)):
            for var in names:
                c = ET.SubElement(connectors, _q("ssd", "Connector"), {"name": var, "kind": kind})
                ET.SubElement(c, _q("ssc", "Real"))
                if kind == "output":
                    producers[var] = name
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
    for name in FMU_NAMES:
        for var in IO[name][0]:
            ET.SubElement(connections, _q("ssd", "Connection"),
                          {"startElement": producers[var], "startConnector": var,
                           "endElement": name, "endConnector": var})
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
    paths = default_fmu_paths(fmu_dir)
    for path in paths.values():
        if not path.exists():
            raise FileNotFoundError(f"{path}: FMU not found; build the FMUs with `evesc build`")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.part")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("SystemStructure.ssd",
                         ET.tostring(system_structure(scn).getroot(), encoding="utf-8", xml_declaration=True))
        for name, path in paths.items():
            archive.write(path, f"resources/{name}.fmu")
    tmp.replace(out)
    return out
