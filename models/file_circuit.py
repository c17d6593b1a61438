"""The ``[ratings]`` and ``[circuit]`` sections of a model file: elements on named nodes.

Every element type of `cosim.models.components` that a file may name is in `ELEMENTS`,
with its node names and fields; a ``HybridBridge`` entry expands to the paper's bridge
around the motor and storage it names.
"""

from __future__ import annotations

from typing import Any

from cosim.models import components, dampers
from cosim.models.file_fields import FieldReader

from cosim.circuit import Circuit, Element
from cosim.errors import CosimError

__all__ = ["CircuitSection", "ELEMENTS", "RATING_FIELDS"]


# -- the loader ----------------------------------------------------------------------------
_PRESETS = {
    "IRF520": dampers.IRF520,
    "IRF9520": dampers.IRF9520,
    "NEAR_IDEAL_SWITCH": dampers.NEAR_IDEAL_SWITCH,
}


RATING_FIELDS = (
    "on_resistance",
    "breakdown_voltage",
    "body_diode_voltage",
    "body_diode_resistance",
    "avalanche_resistance",
    "off_resistance",
    "saturation_current",  # optional conduction limit [A] (gate drive), see `Mosfet`
    "saturation_resistance",  # its output resistance [Ω]
)


#: SI unit of each rating field (`MosfetRatings`).
_RATING_UNITS = dict(zip(RATING_FIELDS, ("Ω", "V", "V", "Ω", "Ω", "Ω", "A", "Ω"), strict=True))


#: Element type -> (class, node names, numeric fields, text fields). Numeric fields take a
#: number or an expression of the parameters; ``ratings`` names a MOSFET type.
ELEMENTS: dict[str, tuple[type, tuple[str, ...], tuple[str, ...], tuple[str, ...]]] = {
    "Resistor": (components.Resistor, ("pos", "neg"), ("resistance",), ("role", "source")),
    "Inductor": (components.Inductor, ("pos", "neg"), ("inductance", "initial_current"), ()),
    "Capacitor": (components.Capacitor, ("pos", "neg"), ("capacitance", "initial_voltage"), ()),
    "VoltageSource": (components.VoltageSource, ("pos", "neg"), ("voltage",), ()),
    "Diode": (
        components.Diode,
        ("anode", "cathode"),
        ("forward_voltage", "on_resistance", "off_resistance"),
        ("role", "source"),
    ),
    "Mosfet": (components.Mosfet, ("drain", "source"), (), ("gate", "ratings", "polarity")),
    "BidirectionalSwitch": (components.BidirectionalSwitch, ("a", "b"), (), ("gate", "ratings")),
    "DCMotor": (
        components.DCMotor,
        ("pos", "neg"),
        (
            "resistance",
            "inductance",
            "torque_constant",
            "gear_ratio",
            "gear_efficiency",
            "rotor_inertia",
            "coulomb_friction",
            "viscous_friction",
        ),
        ("mode", "source"),
    ),
    "Battery": (
        components.Battery,
        ("pos", "neg"),
        ("open_circuit_voltage", "internal_resistance"),
        ("source",),
    ),
    "Supercapacitor": (
        components.Supercapacitor,
        ("pos", "neg"),
        ("capacitance", "esr", "initial_voltage"),
        ("source",),
    ),
}


#: Fields of the fixed-function elements that take the time symbol ``t`` [s].
_TIME_FIELDS = {("VoltageSource", "voltage")}


class CircuitSection(FieldReader):
    """Readers of the ``[ratings]`` and ``[circuit]`` sections."""

    def ratings(self, section: Any) -> dict[str, components.MosfetRatings]:
        out = dict(_PRESETS)
        self.table(section, "ratings", tuple(section) if isinstance(section, dict) else ())
        for rname, spec in section.items():
            field = f"ratings.{rname}"
            self.ident(rname, field)
            self.table(spec, field, (*RATING_FIELDS, "source"), RATING_FIELDS[:4])
            kw = {k: self.number(spec[k], f"{field}.{k}") for k in RATING_FIELDS if k in spec}
            for k in kw:
                self.check_unit(spec[k], f"{field}.{k}", _RATING_UNITS[k])
            for k, v in kw.items():
                if v <= 0 and k != "body_diode_voltage":
                    raise self.err(f"{field}.{k}", f"{v:g} is out of range; accepted: (0, inf)")
            out[rname] = components.MosfetRatings(
                **kw, source=self.text(spec.get("source", ""), f"{field}.source")
            )
        return out

    def circuit(self, section: Any, ratings: dict) -> Circuit:
        self.table(section, "circuit", ("ground", "elements"), ("ground", "elements"))
        ground = section["ground"]
        if not isinstance(ground, list) or not ground:
            raise self.err("circuit.ground", "must be a non-empty list of node names")
        ground = tuple(self.node(g, "circuit.ground") for g in ground)
        items = section["elements"]
        if not isinstance(items, list) or not items:
            raise self.err("circuit.elements", "must be a non-empty array of tables")
        built: list[tuple[str, Element]] = []
        bridges: list[tuple[int, dict, str]] = []
        for k, spec in enumerate(items):
            field = f"circuit.elements[{k}]"
            if not isinstance(spec, dict) or "type" not in spec:
                raise self.err(field, "each element needs a 'type'")
            kind = self.text(spec["type"], f"{field}.type", (*ELEMENTS, "HybridBridge"))
            if kind == "HybridBridge":
                self.table(spec, field, ("type", "motor", "storage", "s12", "s34"))
                bridges.append((len(built), spec, field))
                built.append(("", None))  # type: ignore[arg-type]
                continue
            built.append((field, self.element(kind, spec, field, ratings)))
        by_name = {e.name: (f, e) for f, e in built if e is not None}
        taken: set[str] = set()
        expansions: dict[int, list[Element]] = {}
        for slot, spec, field in bridges:
            motor = self._ref(spec, "motor", field, by_name, components.DCMotor)
            store = self._ref(spec, "storage", field, by_name, Element)
            s12 = self._rating(spec.get("s12", "IRF520"), f"{field}.s12", ratings)
            s34 = self._rating(spec.get("s34", "IRF9520"), f"{field}.s34", ratings)
            try:
                expansions[slot] = dampers.hybrid_bridge(motor, store, s12=s12, s34=s34)
            except ValueError as exc:
                raise self.err(field, str(exc)) from None
            taken |= {motor.name, store.name}
        # The bridge stands where it is listed, with its motor and storage inside it.
        elements: list[Element] = []
        for slot, (_f, e) in enumerate(built):
            if slot in expansions:
                elements.extend(expansions[slot])
            elif e.name not in taken:
                elements.append(e)
        try:
            return Circuit(elements, ground=ground)
        except CosimError as exc:
            raise self.err("circuit", str(exc)) from None

    def _ref(self, spec: dict, key: str, field: str, by_name: dict, cls: type) -> Any:
        if key not in spec:
            raise self.err(field, f"missing key {key!r}")
        name = self.text(spec[key], f"{field}.{key}")
        if name not in by_name or not isinstance(by_name[name][1], cls):
            raise self.err(
                f"{field}.{key}", f"{name!r} is not a {cls.__name__} element of this circuit"
            )
        return by_name[name][1]

    def _rating(self, obj: Any, field: str, ratings: dict) -> components.MosfetRatings:
        return ratings[self.text(obj, field, tuple(ratings))]

    def element(self, kind: str, spec: dict, field: str, ratings: dict) -> Element:
        cls, node_names, numeric, texts = ELEMENTS[kind]
        self.table(spec, field, ("type", "name", "nodes", *numeric, *texts), ("name", "nodes"))
        # Element names end up in symbol names: identifiers only.
        name = self.ident(spec["name"], f"{field}.name")
        nodes = spec["nodes"]
        if not isinstance(nodes, list) or len(nodes) != len(node_names):
            raise self.err(
                f"{field}.nodes", f"{nodes!r} must list {len(node_names)} nodes: {node_names}"
            )
        nodes = [self.node(n, f"{field}.nodes") for n in nodes]
        kw: dict[str, Any] = {}
        for k in numeric:
            if k in spec:
                kw[k] = self.number(spec[k], f"{field}.{k}", time=(kind, k) in _TIME_FIELDS)
        for k in texts:
            if k in spec:
                if k == "ratings":
                    kw[k] = self._rating(spec[k], f"{field}.{k}", ratings)
                elif k == "gate":
                    kw[k] = self.ident(spec[k], f"{field}.{k}")
                else:
                    kw[k] = self.text(spec[k], f"{field}.{k}")
        if "source" in texts and "source" not in kw:
            kw["source"] = self._sources(spec, numeric)
        args: list[Any] = [name, *nodes]
        if kind == "Resistor":
            args.append(kw.pop("resistance", None))
        elif kind in ("Inductor", "Capacitor", "VoltageSource"):
            key = {"Inductor": "inductance", "Capacitor": "capacitance"}.get(kind, "voltage")
            args.append(kw.pop(key, None))
        elif kind in ("Mosfet", "BidirectionalSwitch"):
            for k in ("gate", "ratings"):
                if k not in kw:
                    raise self.err(field, f"missing key {k!r}")
                args.append(kw.pop(k))
        if any(a is None for a in args):
            raise self.err(field, f"a {kind} needs its {numeric[0]}")
        try:
            element = cls(*args, **kw)
        except TypeError as exc:
            raise self.err(field, f"incomplete {kind}: {exc}") from None
        except CosimError as exc:
            raise self.err(field, str(exc)) from None
        # Each field is one of the element's parameters, whose unit the element declares.
        declared = getattr(element, "_params", {})
        for k in numeric:
            if k in spec and k in declared:
                self.check_unit(spec[k], f"{field}.{k}", declared[k].unit)
        return element

    def _sources(self, spec: dict, numeric: tuple[str, ...]) -> str:
        # An element without its own `source` cites its parameters' sources.
        out: list[str] = []
        for k in numeric:
            v = spec.get(k)
            if isinstance(v, str) and v.strip() in self.params:
                s = self.params[v.strip()]["source"]
                if s and s not in out:
                    out.append(s)
        return "; ".join(out)
