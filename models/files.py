"""Model files: a `System` described as data (TOML), loaded without running any code.

A model file names its parameters (value, unit, source, range), lists the circuit's
elements from `cosim.models.components` on named nodes, states the mechanism's equations
as text, and sets the PWM carrier, the control map and the damper. Equations are parsed
by `cosim.models.expressions.parse_expression`, which walks the tree built by
``ast.parse(mode="eval")`` — a parse that never executes anything — accepting only
numbers, known names, ``+ - * / **``, unary signs and calls to a fixed table of
functions, and builds sympy objects directly. ``sympify`` and ``parse_expr`` are never
used: they call ``eval``.

Layout (every section is described in ``models/examples/test_rig.toml``)::

    format = 1
    [system]        name, description, u (default damper command [1])
    [parameters]    NAME = {value, unit, source, range = [lower, upper], description}
    [ratings.NAME]  MOSFET datasheet figures (see `MosfetRatings`), beside the presets
                    IRF520, IRF9520, NEAR_IDEAL_SWITCH
    [circuit]       ground = [...]; [[circuit.elements]] type, name, nodes, fields
    [mechanism]     name, states, inputs, shaft, equations, work, dissipation, stored,
                    signals (and shaft_inertia / shaft_torque when the shaft has no
                    inertia of its own)
    [pwm]           frequency [Hz], resolution_bits, alignment, dead_time [s]
    [control]       scheme, u_r, alpha
    [damper]        motor, storage, gate_logic

Numeric fields take a number or an expression of the file's parameters
(``"R_l / (R_m + R_l)"``). In the mechanism, the shaft state's equation may contain
``tau_damper``, the torque of the coupled motors on the shaft [N·m]; cosim splits it into
the shaft inertia and the mechanism's own torque, and adds the motors' torque, reflected
inertia and friction itself.

The sections are read by `cosim.models.file_circuit` (ratings, circuit) and
`cosim.models.file_mechanism` (mechanism), with the field readers of
`cosim.models.file_fields`; this module reads the rest and builds the `System`.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cosim.models import components, dampers
from cosim.models.file_circuit import CircuitSection
from cosim.models.file_fields import is_plain_number
from cosim.models.file_mechanism import MechanismSection

from cosim.circuit import Circuit
from cosim.control import PWM, ControlMap
from cosim.errors import CosimError, ModelFileError
from cosim.parameters import Parameter
from cosim.system import Damper, System
from cosim.units import (
    to_unit,
)

__all__ = ["load", "loads", "declared_parameters", "is_override_file"]


FORMAT = 1


#: ``[damper] gate_logic``: "hybrid_bridge" (the paper's, kept for existing files) or any
#: named gate logic of the bridge (`cosim.models.dampers.GATE_LOGICS`).
_GATE_LOGIC = {"hybrid_bridge": dampers.bridge_gate_logic, **dampers.GATE_LOGICS}


def load(path: str | Path, *, parameters: Mapping[str, float] | None = None) -> System:
    """Read a model file (TOML) and build its `System`; nothing in the file is executed.

    Parameters
    ----------
    path : str or pathlib.Path
        The ``.toml`` file.
    parameters : mapping, optional
        New values of parameters the file's ``[parameters]`` table declares [their
        units]; checked against the declared ranges, set before anything uses them.

    Raises
    ------
    ModelFileError
        One line naming the file, the field and the offending value or token.
    """
    return loads(_read(path), source=str(path), parameters=parameters)


def loads(
    text: str, *, source: str = "<string>", parameters: Mapping[str, float] | None = None
) -> System:
    """Build a `System` from the text of a model file; see `load`.

    Parameters
    ----------
    text : str
        TOML text of the model file.
    source : str
        Name of the file, used in error messages.
    parameters : mapping, optional
        New values of declared parameters (see `load`).
    """
    return _Loader(_parse(text, source), source, parameters).system()


def declared_parameters(path: str | Path) -> dict[str, dict[str, Any]]:
    """The parameters a model file declares: name -> value, unit, range, source, description.

    ``value`` is in SI and ``unit`` is its SI unit (a value given as ``0.5 mH`` is 0.0005
    H); ``given`` is the value as the file writes it (``"0.5 mH"``) where its unit is not
    SI, else ``""``. ``range`` is the text of the admissible interval (``"[0, inf]"``) [SI];
    values of expressions are evaluated.
    """
    loader = _Loader(_parse(_read(path), str(path)), str(path))
    section = loader.data.get("parameters", {})
    loader.parameters(section)
    return {
        name: {
            "value": loader.values[name],
            "unit": info["unit"],
            "range": Parameter(
                name, loader.values[name], info["unit"], lower=info["lower"], upper=info["upper"]
            ).range_text,
            "source": info["source"],
            "description": info["description"],
            # As written in the file, when that is not SI: "0.5 mH".
            "given": _as_given(loader.values[name], info),
        }
        for name, info in loader.params.items()
    }


def _read(path: str | Path) -> str:
    p = Path(path)
    try:
        return p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ModelFileError(f"{p}: cannot read the model file ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise ModelFileError(f"{p}: the model file is not UTF-8 text") from None


def _parse(text: str, source: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(f"{source}: not valid TOML ({exc})") from None


class _Loader(CircuitSection, MechanismSection):
    """A model file's sections read into a `System` (see the module docstring)."""

    # -- sections ---------------------------------------------------------------------------
    def system(self) -> System:
        d = self.table(
            self.data,
            "",
            (
                "format",
                "system",
                "parameters",
                "ratings",
                "circuit",
                "mechanism",
                "pwm",
                "control",
                "damper",
            ),
            ("format", "system", "circuit", "mechanism", "pwm", "control", "damper"),
        )
        if d["format"] != FORMAT:
            raise self.err("format", f"{d['format']!r} is not supported; accepted: {FORMAT}")
        head = self.table(d["system"], "system", ("name", "description", "u"), ("name",))
        name = self.ident(head["name"], "system.name")
        description = self.text(head.get("description", ""), "system.description")
        self.parameters(d.get("parameters", {}))
        ratings = self.ratings(d.get("ratings", {}))
        circuit = self.circuit(d["circuit"], ratings)
        mechanism = self.mechanism(d["mechanism"])
        pwm = self.pwm(d["pwm"])
        control = self.control(d["control"])
        damper = self.damper(d["damper"], circuit, control)
        u = self.number(head.get("u", 0.5), "system.u")
        if not 0.0 <= u <= 1.0:
            raise self.err("system.u", f"{u:g} is out of range; accepted: [0, 1]")
        return System(
            name=name,
            description=description,
            circuit=circuit,
            mechanism=mechanism,
            damper=damper,
            pwm=pwm,
            u=float(u),
        )

    def parameters(self, section: Any) -> None:
        self.table(section, "parameters", tuple(section) if isinstance(section, dict) else ())
        unknown = sorted(set(self.overrides) - set(section))
        if unknown:
            raise ModelFileError(
                f"{self.src}: parameter {unknown[0]!r} is not declared; accepted: "
                + ", ".join(section)
            )
        for pname, spec in section.items():
            field = f"parameters.{pname}"
            self.fresh(pname, field, set())
            if not isinstance(spec, dict):
                spec = {"value": spec}
            self.table(spec, field, ("value", "unit", "source", "range", "description"), ("value",))
            given, si, factor = self.declared_unit(spec, field)
            value = self.number(spec["value"], f"{field}.value")
            if is_plain_number(spec["value"]):
                value *= factor
            else:
                self.expression_in_si(spec["value"], f"{field}.value", given, si, factor)
            if pname in self.overrides:
                value = self.units(to_unit, self.overrides[pname], si, pname, field=field)
            lower, upper = -math.inf, math.inf
            if "range" in spec:
                rng = spec["range"]
                if not isinstance(rng, list) or len(rng) != 2:
                    raise self.err(f"{field}.range", f"{rng!r} must be [lower, upper]")
                # The range is in the parameter's unit, like its value.
                lower, upper = (
                    _bound(self, rng[0], f"{field}.range") * factor,
                    _bound(self, rng[1], f"{field}.range") * factor,
                )
            try:
                Parameter(pname, value, si, lower=lower, upper=upper)
            except CosimError as exc:
                raise self.err(field, str(exc)) from None
            self.values[pname] = float(value)
            self.params[pname] = {
                "unit": si,
                "given": given,
                "factor": factor,
                "source": self.text(spec.get("source", ""), f"{field}.source"),
                "description": self.text(spec.get("description", ""), f"{field}.description"),
                "lower": lower,
                "upper": upper,
            }

    def pwm(self, section: Any) -> PWM:
        f = "pwm"
        self.table(
            section, f, ("frequency", "resolution_bits", "alignment", "dead_time"), ("frequency",)
        )
        bits = section.get("resolution_bits")
        if bits is not None and (isinstance(bits, bool) or not isinstance(bits, int)):
            raise self.err(f"{f}.resolution_bits", f"{bits!r} must be an integer")
        self.check_unit(section["frequency"], f"{f}.frequency", "Hz")
        self.check_unit(section.get("dead_time", 0.0), f"{f}.dead_time", "s")
        try:
            return PWM(
                float(self.number(section["frequency"], f"{f}.frequency")),
                resolution_bits=bits,
                alignment=self.text(section.get("alignment", "edge"), f"{f}.alignment"),
                dead_time=float(self.number(section.get("dead_time", 0.0), f"{f}.dead_time")),
            )
        except CosimError as exc:
            raise self.err(f, str(exc)) from None

    def control(self, section: Any) -> ControlMap:
        f = "control"
        self.table(section, f, ("scheme", "u_r", "alpha"), ("scheme",))
        try:
            return ControlMap(
                self.text(section["scheme"], f"{f}.scheme"),
                float(self.number(section.get("u_r", 0.5), f"{f}.u_r")),
                float(self.number(section.get("alpha", 0.5), f"{f}.alpha")),
            )
        except CosimError as exc:
            raise self.err(f, str(exc)) from None

    def damper(self, section: Any, circuit: Circuit, control: ControlMap) -> Damper:
        f = "damper"
        self.table(section, f, ("motor", "storage", "gate_logic"), ("motor", "storage"))
        elems = circuit.element_map
        motor = self.text(section["motor"], f"{f}.motor")
        if not isinstance(elems.get(motor), components.DCMotor):
            raise self.err(f"{f}.motor", f"{motor!r} is not a DCMotor of the circuit")
        storage = self.text(section["storage"], f"{f}.storage")
        if storage not in elems:
            raise self.err(f"{f}.storage", f"{storage!r} is not an element of the circuit")
        logic = self.text(
            section.get("gate_logic", "hybrid_bridge"), f"{f}.gate_logic", tuple(_GATE_LOGIC)
        )
        return Damper(motor, storage, control, _GATE_LOGIC[logic])


def _as_given(value: float, info: Mapping[str, Any]) -> str:
    if not info["given"] or info["factor"] == 1.0:
        return ""
    return f"{value / info['factor']:.12g} {info['given']}"


def _bound(loader: _Loader, obj: Any, field: str) -> float:
    if isinstance(obj, float) and math.isinf(obj):
        return obj
    return float(loader.number(obj, field))


def is_override_file(path: str | Path) -> bool:
    """Whether ``path`` is an override file (``system = ...``, no ``format``): a fitted
    model, as `cosim calibrate` writes it (`cosim.models.load_override_file` reads it)."""
    import tomllib

    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        return False
    # A model file has a [system] table; an override file names its base system.
    return isinstance(data.get("system"), str) and "format" not in data
