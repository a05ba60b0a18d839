"""Turn pythonfmu's modelDescription.xml into the one a careful FMI 2.0 exporter would write.

pythonfmu 0.7.0 writes no units, no InitialUnknowns, no output dependencies and leaves
variability to whatever the slave declared (an Integer input without variability is
``continuous``, which FMI 2.0 forbids). :func:`finalize_model_description` rewrites the XML
from per-variable metadata (:class:`VarMeta`), keeping pythonfmu's guid, variable order and
value references, because the binary wrapper and the slave's ``vars`` dictionary depend on them.
"""
from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Optional

__all__ = [
    "BaseUnit",
    "ModelDescriptionError",
    "UnitError",
    "VarMeta",
    "finalize_model_description",
    "parse_unit",
]


class ModelDescriptionError(ValueError):
    """The modelDescription and the metadata disagree, or FMI 2.0 forbids what was asked."""


class UnitError(ModelDescriptionError):
    """A unit string that cannot be expressed in SI base units."""


# ---------------------------------------------------------------------------------------------
# Variable metadata
# ---------------------------------------------------------------------------------------------

_VARIABILITIES = ("constant", "fixed", "tunable", "discrete", "continuous")
_DIMENSIONLESS = ("", "1")


@dataclass(frozen=True)
class VarMeta:
    """What pythonfmu does not know about one FMU variable.

    Parameters
    ----------
    unit : str
        Unit in Modelica/FMI syntax (``"m/s2"``, ``"N.m.s/rad"``, ``"kg.m2"``); ``"1"`` or ``""``
        for dimensionless, which is then written without a ``unit`` attribute.
    description : str
        One line for the ``description`` attribute; must not be empty.
    depends_on : tuple of str or None
        Outputs only, and required for them: names of the inputs the output depends on at a
        communication point (direct feedthrough); ``()`` means none.
    initial_depends_on : tuple of str or None
        Outputs only: names of the inputs and parameters the output's initial value depends
        on (``ModelStructure/InitialUnknowns``). ``None`` writes no ``dependencies``
        attribute, which FMI 2.0 reads as "depends on all knowns".
    variability : str or None
        Override of the variability pythonfmu wrote. Needed for a Real output that is
        piecewise constant (``"discrete"``) or to declare a parameter ``"tunable"``.
    start : float, int, str or None
        Parameters and inputs only: the exact start value, written with all the digits a
        float needs to round-trip (pythonfmu writes 16 significant digits, which loses the
        last bit of e.g. pi/2). It must agree with the start pythonfmu read from the slave.
        ``None`` keeps pythonfmu's.
    """

    unit: str = "1"
    description: str = ""
    depends_on: Optional[tuple[str, ...]] = None
    initial_depends_on: Optional[tuple[str, ...]] = None
    variability: Optional[str] = None
    start: Any = None

    def __post_init__(self) -> None:
        # Tuples keep the dataclass hashable and stop a caller's list from changing later.
        for name in ("depends_on", "initial_depends_on"):
            value = getattr(self, name)
            if value is not None:
                if isinstance(value, str):
                    raise TypeError(f"VarMeta.{name} must be a tuple of names, not the string {value!r}")
                object.__setattr__(self, name, tuple(value))
        if self.variability is not None and self.variability not in _VARIABILITIES:
            raise ValueError(f"VarMeta.variability={self.variability!r}: must be one of {_VARIABILITIES}")

    @property
    def is_dimensionless(self) -> bool:
        """True if the variable gets no ``unit`` attribute."""
        return self.unit.strip() in _DIMENSIONLESS


# ---------------------------------------------------------------------------------------------
# Units
# ---------------------------------------------------------------------------------------------

_BASE_NAMES = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")


@dataclass(frozen=True)
class BaseUnit:
    """SI base-unit exponents and a factor, as in FMI 2.0's ``<BaseUnit>`` element.

    A value ``v`` in this unit is ``factor * v`` in the SI base units
    ``kg^kg * m^m * s^s * A^A * K^K * mol^mol * cd^cd * rad^rad``.
    """

    kg: int = 0
    m: int = 0
    s: int = 0
    A: int = 0
    K: int = 0
    mol: int = 0
    cd: int = 0
    rad: int = 0
    factor: float = 1.0

    def __mul__(self, other: "BaseUnit") -> "BaseUnit":
        exps = {n: getattr(self, n) + getattr(other, n) for n in _BASE_NAMES}
        return BaseUnit(**exps, factor=self.factor * other.factor)

    def __pow__(self, power: int) -> "BaseUnit":
        exps = {n: getattr(self, n) * power for n in _BASE_NAMES}
        return BaseUnit(**exps, factor=self.factor**power)

    def to_attrib(self) -> dict[str, str]:
        """Attributes of the ``<BaseUnit>`` element: non-zero exponents, factor if not 1."""
        attrib = {n: str(getattr(self, n)) for n in _BASE_NAMES if getattr(self, n) != 0}
        if self.factor != 1.0:
            attrib["factor"] = repr(float(self.factor))
        return attrib


_DIMLESS = BaseUnit()

# Symbols the kit uses, plus the usual SI derived units. Prefixed forms (mm, ms, kN, ...) are
# derived below so that the table stays short.
KNOWN_UNITS: dict[str, BaseUnit] = {
    "kg": BaseUnit(kg=1),
    "g": BaseUnit(kg=1, factor=1e-3),
    "m": BaseUnit(m=1),
    "s": BaseUnit(s=1),
    "min": BaseUnit(s=1, factor=60.0),
    "h": BaseUnit(s=1, factor=3600.0),
    "A": BaseUnit(A=1),
    "K": BaseUnit(K=1),
    "mol": BaseUnit(mol=1),
    "cd": BaseUnit(cd=1),
    "rad": BaseUnit(rad=1),
    "sr": BaseUnit(rad=2),
    "deg": BaseUnit(rad=1, factor=math.pi / 180.0),
    "rev": BaseUnit(rad=1, factor=2.0 * math.pi),
    "N": BaseUnit(kg=1, m=1, s=-2),
    "J": BaseUnit(kg=1, m=2, s=-2),
    "W": BaseUnit(kg=1, m=2, s=-3),
    "Pa": BaseUnit(kg=1, m=-1, s=-2),
    "Hz": BaseUnit(s=-1),
    "V": BaseUnit(kg=1, m=2, s=-3, A=-1),
    "C": BaseUnit(A=1, s=1),
    "Ohm": BaseUnit(kg=1, m=2, s=-3, A=-2),
}

_PREFIXES = {"G": 1e9, "M": 1e6, "k": 1e3, "d": 1e-1, "c": 1e-2, "m": 1e-3, "u": 1e-6, "n": 1e-9}
_FACTOR_RE = re.compile(r"^([A-Za-z]+)(-?\d+)?$")


def _parse_symbol(symbol: str, unit: str, table: Mapping[str, BaseUnit]) -> BaseUnit:
    if symbol in table:
        return table[symbol]
    prefix, rest = symbol[:1], symbol[1:]
    if prefix in _PREFIXES and rest in table:
        base = table[rest]
        return BaseUnit(**{n: getattr(base, n) for n in _BASE_NAMES}, factor=base.factor * _PREFIXES[prefix])
    raise UnitError(
        f"unit {unit!r}: unknown symbol {symbol!r}; known are {sorted(table)} (with SI prefixes "
        f"{''.join(_PREFIXES)}); pass extra_units to finalize_model_description to add one"
    )


def _parse_factors(text: str, unit: str, table: Mapping[str, BaseUnit]) -> BaseUnit:
    """``unit_factors`` of the Modelica grammar: factors joined by '.', or a parenthesised expr."""
    text = text.strip()
    if text.startswith("(") and text.endswith(")"):
        return _parse_expression(text[1:-1], unit, table)
    if text == "1":
        return _DIMLESS
    result = _DIMLESS
    for token in text.split("."):
        match = _FACTOR_RE.match(token)
        if match is None:
            raise UnitError(f"unit {unit!r}: cannot read the factor {token!r} (expected e.g. 'm', 's2', 'm-1')")
        symbol, exponent = match.group(1), int(match.group(2) or 1)
        result = result * _parse_symbol(symbol, unit, table) ** exponent
    return result


def _split_top_level(text: str, unit: str) -> list[str]:
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth -= 1
            if depth < 0:
                raise UnitError(f"unit {unit!r}: unbalanced parentheses")
        elif ch == "/" and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    if depth != 0:
        raise UnitError(f"unit {unit!r}: unbalanced parentheses")
    parts.append(text[start:])
    return parts


def _parse_expression(text: str, unit: str, table: Mapping[str, BaseUnit]) -> BaseUnit:
    parts = _split_top_level(text, unit)
    if len(parts) > 2:
        raise UnitError(f"unit {unit!r}: more than one '/' is ambiguous; write e.g. 'm/s2' or 'kg/(m.s)'")
    numerator = _parse_factors(parts[0], unit, table)
    if len(parts) == 1:
        return numerator
    denominator_text = parts[1].strip()
    # Modelica allows a single factor or a parenthesised expression after '/': "kg/m.s" would
    # silently mean (kg/m).s to one reader and kg/(m.s) to another.
    if "." in denominator_text and not denominator_text.startswith("("):
        raise UnitError(f"unit {unit!r}: write the denominator in parentheses, e.g. 'kg/(m.s)'")
    return numerator * _parse_factors(denominator_text, unit, table) ** -1


def parse_unit(unit: str, extra_units: Optional[Mapping[str, BaseUnit]] = None) -> BaseUnit:
    """Express a Modelica/FMI unit string in SI base units.

    Parameters
    ----------
    unit : str
        E.g. ``"N.m.s/rad"``, ``"m/s2"``, ``"kg.m2"``, ``"1/s"``, ``"kg/(m.s)"``.
    extra_units : mapping of str to BaseUnit, optional
        Symbols to add to :data:`KNOWN_UNITS`.

    Returns
    -------
    BaseUnit

    Raises
    ------
    UnitError
        If a symbol is unknown or the syntax is ambiguous.
    """
    table = {**KNOWN_UNITS, **(extra_units or {})}
    text = unit.strip()
    if not text:
        raise UnitError("empty unit string; use '1' for a dimensionless quantity")
    return _parse_expression(text, unit, table)


# ---------------------------------------------------------------------------------------------
# The model description
# ---------------------------------------------------------------------------------------------

# Child order required by fmi2ModelDescription.xsd (an xs:sequence).
_ROOT_CHILD_ORDER = (
    "ModelExchange",
    "CoSimulation",
    "UnitDefinitions",
    "TypeDefinitions",
    "LogCategories",
    "DefaultExperiment",
    "VendorAnnotations",
    "ModelVariables",
    "ModelStructure",
)
_SV_ATTR_ORDER = ("name", "valueReference", "description", "causality", "variability", "initial",
                  "canHandleMultipleSetPerTimeInstant")
_REAL_ATTR_ORDER = ("declaredType", "quantity", "unit", "displayUnit", "relativeQuantity", "min", "max",
                    "nominal", "unbounded", "start", "derivative", "reinit")
_DEFAULT_EXPERIMENT_KEYS = {"start_time": "startTime", "stop_time": "stopTime", "step_size": "stepSize",
                            "tolerance": "tolerance"}


@dataclass
class _Var:
    """One ScalarVariable while it is being rewritten."""

    index: int  # 1-based, as ModelStructure counts
    element: ET.Element
    type_element: ET.Element
    meta: VarMeta
    name: str = field(init=False)

    def __post_init__(self) -> None:
        self.name = self.element.get("name")

    @property
    def type_name(self) -> str:
        return self.type_element.tag

    @property
    def causality(self) -> str:
        return self.element.get("causality", "local")

    @property
    def variability(self) -> str:
        return self.element.get("variability", "continuous")

    @property
    def initial(self) -> Optional[str]:
        return self.element.get("initial")


def _reorder(element: ET.Element, order: tuple[str, ...]) -> None:
    """Reorder attributes so the written XML reads in the order of the FMI schema."""
    attrib = dict(element.attrib)
    rank = {k: i for i, k in enumerate(order)}
    element.attrib.clear()
    for key in sorted(attrib, key=lambda k: rank.get(k, len(order))):
        element.set(key, attrib[key])


def _fix_variable(var: _Var) -> None:
    """Make causality, variability, initial and start legal for FMI 2.0 and the kit."""
    el, meta = var.element, var.meta
    causality = var.causality
    declared = meta.variability or el.get("variability")

    if causality == "parameter":
        if var.type_name == "String":
            # The kit reads strings (file names) once, at initialization.
            if meta.variability == "tunable":
                raise ModelDescriptionError(f"{var.name}: String parameters are fixed in this kit, not tunable")
            variability = "fixed"
        elif declared is None:
            variability = "fixed"  # the conservative claim: no promise of change during the run
        elif declared in ("fixed", "tunable"):
            variability = declared
        else:
            raise ModelDescriptionError(
                f"{var.name}: a parameter must be fixed or tunable, not {declared!r}")
        el.set("variability", variability)
        el.set("initial", "exact")
        if var.type_element.get("start") is None:
            raise ModelDescriptionError(f"{var.name}: parameter without start value (FMI 2.0 requires one)")

    elif causality == "input":
        if var.type_name == "Real":
            variability = declared or "continuous"
            if variability not in ("continuous", "discrete"):
                raise ModelDescriptionError(f"{var.name}: a Real input must be continuous or discrete, not {variability!r}")
        else:
            variability = "discrete"
            if meta.variability not in (None, "discrete"):
                raise ModelDescriptionError(f"{var.name}: a {var.type_name} input must be discrete")
        if variability == "continuous":
            el.attrib.pop("variability", None)  # the default, as the Reference FMUs write it
        else:
            el.set("variability", variability)
        # FMI 2.0 forbids 'initial' on inputs; their start is mandatory.
        el.attrib.pop("initial", None)
        if var.type_element.get("start") is None:
            raise ModelDescriptionError(f"{var.name}: input without start value (FMI 2.0 requires one)")

    elif causality == "output":
        if var.type_name == "Real":
            variability = declared or "continuous"
            if variability not in ("continuous", "discrete"):
                raise ModelDescriptionError(f"{var.name}: a Real output must be continuous or discrete, not {variability!r}")
        else:
            variability = "discrete"
            if meta.variability not in (None, "discrete"):
                raise ModelDescriptionError(f"{var.name}: a {var.type_name} output must be discrete")
        if variability == "continuous":
            el.attrib.pop("variability", None)
        else:
            el.set("variability", variability)
        # Outputs are computed by the FMU (at the latest in exitInitializationMode): a start
        # value would be a second, unchecked source of the initial output.
        el.set("initial", "calculated")
        var.type_element.attrib.pop("start", None)

    elif causality in ("local", "calculatedParameter"):
        # The kit does not export these; leave pythonfmu's choice but refuse illegal ones.
        if causality == "calculatedParameter" and declared not in (None, "fixed", "tunable"):
            raise ModelDescriptionError(f"{var.name}: a calculatedParameter must be fixed or tunable")
        if meta.variability is not None:
            el.set("variability", meta.variability)
    else:
        raise ModelDescriptionError(f"{var.name}: causality {causality!r} is not supported by this tool")

    if var.type_name != "Real" and el.get("variability") == "continuous":
        raise ModelDescriptionError(f"{var.name}: a {var.type_name} variable cannot be continuous")


def _format_start(type_name: str, value: Any) -> str:
    if type_name == "Real":
        return repr(float(value))  # shortest string that reads back as the same double
    if type_name in ("Integer", "Enumeration"):
        return str(int(value))
    if type_name == "Boolean":
        return "true" if value else "false"
    return str(value)


def _same_start(type_name: str, old: str, new: str) -> bool:
    if type_name == "Real":
        a, b = float(old), float(new)
        # pythonfmu keeps 16 significant digits: half a unit of the 16th digit is < 1e-15.
        return a == b or math.isclose(a, b, rel_tol=1e-15, abs_tol=0.0)
    return old == new


def _apply_start(var: _Var) -> None:
    """Write ``meta.start`` exactly, after checking it against the slave's own start."""
    if var.meta.start is None:
        return
    if var.causality not in ("parameter", "input"):
        raise ModelDescriptionError(f"{var.name}: a start value is for parameters and inputs, not a {var.causality}")
    new = _format_start(var.type_name, var.meta.start)
    old = var.type_element.get("start")
    if old is not None and not _same_start(var.type_name, old, new):
        raise ModelDescriptionError(
            f"{var.name}: declared start {new} disagrees with the start {old} the slave itself reports")
    var.type_element.set("start", new)


def _resolve(names: tuple[str, ...], by_name: Mapping[str, _Var], owner: str, what: str,
             allowed: Callable[[_Var], bool], allowed_text: str) -> list[int]:
    if len(set(names)) != len(names):
        raise ModelDescriptionError(f"{owner}: {what} lists a name twice: {names}")
    indices = []
    for name in names:
        if name not in by_name:
            raise ModelDescriptionError(f"{owner}: {what} names {name!r}, which is not a variable of the model")
        dep = by_name[name]
        if not allowed(dep):
            raise ModelDescriptionError(
                f"{owner}: {what} names {name!r} (causality {dep.causality!r}), but only {allowed_text} may appear there")
        indices.append(dep.index)
    return sorted(indices)  # FMI 2.0: "ordered according to size, starting with the smallest index"


def _unknown(parent: ET.Element, index: int, dependencies: Optional[list[int]]) -> None:
    attrib = {"index": str(index)}
    if dependencies is not None:
        attrib["dependencies"] = " ".join(map(str, dependencies))
        if dependencies:
            # 'dependent' claims no structure (no linearity), which is always true.
            attrib["dependenciesKind"] = " ".join(["dependent"] * len(dependencies))
    ET.SubElement(parent, "Unknown", attrib)


def finalize_model_description(
    xml_text: str,
    variables: Mapping[str, VarMeta],
    *,
    description: str,
    default_experiment: Optional[Mapping[str, float]] = None,
    author: Optional[str] = None,
    version: Optional[str] = None,
    license: Optional[str] = None,
    copyright: Optional[str] = None,
    generation_tool: Optional[str] = None,
    extra_units: Optional[Mapping[str, BaseUnit]] = None,
) -> str:
    """Rewrite pythonfmu's modelDescription.xml with units, descriptions and model structure.

    Parameters
    ----------
    xml_text : str
        modelDescription.xml as pythonfmu wrote it.
    variables : mapping of str to VarMeta
        Metadata for every variable, by name; must match the XML's variables exactly.
    description : str
        The model's ``description`` attribute.
    default_experiment : mapping, optional
        Keys ``start_time``, ``stop_time``, ``step_size``, ``tolerance`` [s, s, s, 1]; replaces
        pythonfmu's ``DefaultExperiment``. ``None`` keeps whatever pythonfmu wrote.
    author, version, license, copyright : str, optional
        Attributes of ``fmiModelDescription``; ``None`` leaves them untouched.
    generation_tool : str, optional
        The ``generationTool`` attribute (the kit and its version); ``None`` keeps pythonfmu's.
    extra_units : mapping of str to BaseUnit, optional
        Unit symbols beyond :data:`KNOWN_UNITS`.

    Returns
    -------
    str
        The new modelDescription.xml, UTF-8 declared, indented.

    Raises
    ------
    ModelDescriptionError
        If a variable has no metadata or metadata names no variable, an output's dependencies
        are missing or name a non-input, or a requested combination is illegal in FMI 2.0.
    UnitError
        If a unit cannot be expressed in SI base units.
    """
    try:
        root = ET.fromstring(xml_text)
    except ET.ParseError as exc:
        raise ModelDescriptionError(f"modelDescription.xml is not well-formed XML: {exc}") from exc
    if root.tag != "fmiModelDescription" or root.get("fmiVersion") != "2.0":
        raise ModelDescriptionError(
            f"expected an FMI 2.0 fmiModelDescription, got <{root.tag} fmiVersion={root.get('fmiVersion')!r}>")
    model_variables = root.find("ModelVariables")
    if model_variables is None:
        raise ModelDescriptionError("modelDescription.xml has no ModelVariables")

    # -- match variables and metadata, in both directions --------------------------------------
    svs = model_variables.findall("ScalarVariable")
    xml_names = [sv.get("name") for sv in svs]
    missing = [n for n in xml_names if n not in variables]
    unknown = [n for n in variables if n not in set(xml_names)]
    if missing or unknown:
        parts = []
        if missing:
            parts.append(f"variables without metadata: {missing}")
        if unknown:
            parts.append(f"metadata for variables the FMU does not have: {unknown}")
        raise ModelDescriptionError("; ".join(parts))

    vars_: list[_Var] = []
    for i, sv in enumerate(svs, start=1):
        type_elements = [c for c in sv if c.tag in ("Real", "Integer", "Boolean", "String", "Enumeration")]
        if len(type_elements) != 1:
            raise ModelDescriptionError(f"{sv.get('name')}: expected exactly one type element")
        vars_.append(_Var(index=i, element=sv, type_element=type_elements[0], meta=variables[sv.get("name")]))
    by_name = {v.name: v for v in vars_}

    # -- variables: description, legal attributes, unit ----------------------------------------
    units_used: dict[str, BaseUnit] = {}
    for var in vars_:
        meta = var.meta
        if not meta.description.strip():
            raise ModelDescriptionError(f"{var.name}: empty description (every variable needs one)")
        if var.causality != "output" and (meta.depends_on is not None or meta.initial_depends_on is not None):
            raise ModelDescriptionError(
                f"{var.name}: depends_on/initial_depends_on are for outputs, but this is a {var.causality}")
        var.element.set("description", meta.description.strip())
        _apply_start(var)
        _fix_variable(var)
        if meta.is_dimensionless:
            var.type_element.attrib.pop("unit", None)
        elif var.type_name != "Real":
            raise ModelDescriptionError(
                f"{var.name}: unit {meta.unit!r} on a {var.type_name} variable; FMI 2.0 gives units to Real only")
        else:
            unit = meta.unit.strip()
            units_used[unit] = parse_unit(unit, extra_units)
            var.type_element.set("unit", unit)
        _reorder(var.element, _SV_ATTR_ORDER)
        if var.type_name == "Real":
            _reorder(var.type_element, _REAL_ATTR_ORDER)

    # -- UnitDefinitions -------------------------------------------------------------------------
    for old in root.findall("UnitDefinitions"):
        root.remove(old)
    if units_used:
        unit_definitions = ET.SubElement(root, "UnitDefinitions")
        for name in sorted(units_used):
            unit_el = ET.SubElement(unit_definitions, "Unit", {"name": name})
            ET.SubElement(unit_el, "BaseUnit", units_used[name].to_attrib())

    # -- DefaultExperiment ---------------------------------------------------------------------
    if default_experiment is not None:
        bad = set(default_experiment) - set(_DEFAULT_EXPERIMENT_KEYS)
        if bad:
            raise ModelDescriptionError(
                f"default_experiment: unknown keys {sorted(bad)}; use {sorted(_DEFAULT_EXPERIMENT_KEYS)}")
        for old in root.findall("DefaultExperiment"):
            root.remove(old)
        attrib = {_DEFAULT_EXPERIMENT_KEYS[k]: repr(float(v)) for k, v in default_experiment.items()
                  if v is not None}
        start, stop = float(default_experiment.get("start_time", 0.0)), default_experiment.get("stop_time")
        if stop is not None and float(stop) <= start:
            raise ModelDescriptionError(f"default_experiment: stop_time={stop} must exceed start_time={start}")
        if default_experiment.get("step_size") is not None and float(default_experiment["step_size"]) <= 0:
            raise ModelDescriptionError("default_experiment: step_size must be > 0")
        ET.SubElement(root, "DefaultExperiment", attrib)

    # -- ModelStructure --------------------------------------------------------------------------
    for old in root.findall("ModelStructure"):
        root.remove(old)
    structure = ET.SubElement(root, "ModelStructure")
    outputs = [v for v in vars_ if v.causality == "output"]
    if outputs:
        outputs_el = ET.SubElement(structure, "Outputs")
        initial_el = ET.SubElement(structure, "InitialUnknowns")
        for var in outputs:
            if var.meta.depends_on is None:
                raise ModelDescriptionError(
                    f"{var.name}: output without depends_on; declare the inputs it depends on, () for none")
            deps = _resolve(var.meta.depends_on, by_name, var.name, "depends_on",
                            lambda d: d.causality == "input", "inputs")
            _unknown(outputs_el, var.index, deps)
        for var in outputs:  # all outputs are initial="calculated", hence all are InitialUnknowns
            init_deps = None
            if var.meta.initial_depends_on is not None:
                init_deps = _resolve(var.meta.initial_depends_on, by_name, var.name, "initial_depends_on",
                                     lambda d: d.causality == "input" or d.initial == "exact",
                                     "inputs and variables with initial='exact' (parameters)")
            _unknown(initial_el, var.index, init_deps)
    other_calculated = [v for v in vars_ if v.causality == "calculatedParameter"]
    if other_calculated:
        raise ModelDescriptionError(
            f"calculatedParameter variables {[v.name for v in other_calculated]} need InitialUnknowns "
            "dependencies this tool does not model yet")

    # -- model attributes ----------------------------------------------------------------------
    if not description.strip():
        raise ModelDescriptionError("the model description must not be empty")
    root.set("description", description.strip())
    for key, value in (("author", author), ("version", version), ("license", license), ("copyright", copyright),
                       ("generationTool", generation_tool)):
        if value is not None:
            root.set(key, value)

    # -- schema order and text -------------------------------------------------------------------
    children = list(root)
    unknown_children = [c.tag for c in children if c.tag not in _ROOT_CHILD_ORDER]
    if unknown_children:
        raise ModelDescriptionError(f"unexpected elements in fmiModelDescription: {unknown_children}")
    for child in children:
        root.remove(child)
    for child in sorted(children, key=lambda c: _ROOT_CHILD_ORDER.index(c.tag)):
        root.append(child)
    for el in root.iter():
        # pythonfmu's toprettyxml() whitespace would otherwise be re-indented twice.
        el.text = None if el.text is None or not el.text.strip() else el.text
        el.tail = None
    ET.indent(root, space="  ")
    body = ET.tostring(root, encoding="unicode")
    return f'<?xml version="1.0" encoding="UTF-8"?>\n{body}\n'
