"""The paper's hybrid four-switch H-bridge damper (paper Fig. scheme-bidirection).

Nodes: the damper motor between ``A`` (+) and ``B`` (−); ``S1: A–X``, ``S2: B–X``,
``S3: Y–A``, ``S4: Y–B``; the storage between ``X`` (+) and ``Y`` (−), ``Y`` the reference.
S1 and S2 are back-to-back N-channel pairs (they must block both polarities); S3 and S4
are P-channel MOSFETs whose body diodes form the low side of a rectifier bridge
(conducting from Y towards A or B only).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import sympy as sp
from cosim.models.components import BidirectionalSwitch, DCMotor, Mosfet, MosfetRatings

from cosim.circuit import Circuit, Element
from cosim.control import Window
from cosim.errors import ParameterError
from cosim.system import System

__all__ = [
    "hybrid_bridge",
    "limit_conduction",
    "bridge_gate_logic",
    "GateTable",
    "GATE_LOGICS",
    "MODES",
    "gate_table",
    "IRF520",
    "IRF9520",
    "NEAR_IDEAL_SWITCH",
]


def _datasheet_fit(part: str, *, on_resistance: float, diode_resistance: float) -> MosfetRatings:
    """A 100 V MOSFET from its datasheet's R_DS(on) [Ω], V_(BR)DSS and V_SD, the body diode
    fitted as 0.7 V plus ``diode_resistance`` [Ω]; the avalanche slope and the leakage
    are cosim's choice, `MosfetRatings`' defaults (1 Ω, 1 MΩ), the same for every part."""
    return MosfetRatings(
        on_resistance=on_resistance,
        breakdown_voltage=100.0,
        body_diode_voltage=0.7,
        body_diode_resistance=diode_resistance,
        source=f"{part} datasheet (R_DS(on), V_(BR)DSS, V_SD); PWL fit and leakage: cosim choice",
    )


#: IRF520 (N-channel): R_DS(on) <= 0.27 Ω, V_(BR)DSS 100 V, V_SD <= 1.6 V at 10 A.
#: The body diode is fitted as 0.7 V + 0.09 Ω (0.7 V at low current, 1.6 V at 10 A).
IRF520 = _datasheet_fit("IRF520", on_resistance=0.27, diode_resistance=0.09)
#: IRF9520 (P-channel): R_DS(on) <= 0.60 Ω, V_(BR)DSS −100 V, V_SD <= 1.5 V at 6 A.
IRF9520 = _datasheet_fit("IRF9520", on_resistance=0.60, diode_resistance=0.13)
#: A near-ideal switch for the paper's "ideal VIA" damper: 1 mΩ channel.
NEAR_IDEAL_SWITCH = MosfetRatings(
    on_resistance=1e-3,
    breakdown_voltage=200.0,
    body_diode_voltage=0.7,
    body_diode_resistance=0.01,
    avalanche_resistance=0.1,
    off_resistance=1e6,
    source="cosim choice for the ideal-VIA damper (paper gives only d̄ and α)",
)


def hybrid_bridge(
    motor: DCMotor,
    storage: Element,
    *,
    s12: MosfetRatings = IRF520,
    s34: MosfetRatings = IRF9520,
) -> list[Element]:
    """Elements of the hybrid H-bridge around ``motor`` (on nodes A, B) and ``storage``
    (on nodes X, Y).

    Parameters
    ----------
    motor : DCMotor
        The damper motor, connected ``A`` (+) to ``B`` (−).
    storage : Element
        Load or storage element connected ``X`` (+) to ``Y`` (−).
    s12, s34 : MosfetRatings
        MOSFET types of the back-to-back pairs S1, S2 and of the P-channel S3, S4.
    """
    if motor.nodes != ("A", "B"):
        raise ValueError(f"damper motor must sit on nodes ('A', 'B'), not {motor.nodes}")
    if storage.nodes[:2] != ("X", "Y"):
        raise ValueError(f"storage must sit on nodes ('X', 'Y'), not {storage.nodes}")
    return [
        motor,
        BidirectionalSwitch("S1", "A", "X", "S1", s12),
        BidirectionalSwitch("S2", "B", "X", "S2", s12),
        Mosfet("S3", "Y", "A", "S3", s34, polarity="p"),
        Mosfet("S4", "Y", "B", "S4", s34, polarity="p"),
        storage,
    ]


def limit_conduction(
    system: System,
    saturation_current: float,
    saturation_resistance: float | None = None,
    *,
    switches: tuple[str, ...] = ("S1", "S2"),
) -> System:
    """A copy of ``system`` whose bridge switches ``switches`` have a conduction limit.

    An under-driven gate caps a MOSFET's forward current at I_sat (see `Mosfet`). By
    default the limit goes on S1 and S2, the switches the regenerated current passes
    through in every gate logic (S3, S4 carry it in their body-diode direction).

    Parameters
    ----------
    system : System
        A system on the hybrid bridge (or any with MOSFET elements of these names).
    saturation_current : float
        I_sat of each switch [A], > 0 (parameters ``<switch>.saturation_current``).
    saturation_resistance : float, optional
        Output resistance while limited [Ω] (default: see `Mosfet`).
    switches : tuple of str
        Names of the `BidirectionalSwitch` or `Mosfet` elements to limit.

    Returns
    -------
    System
        The same system (parameters, overrides, control) with the limited switches.
    """
    by_name = {e.name: e for e in system.circuit.elements}
    for name in switches:
        if not isinstance(by_name.get(name), BidirectionalSwitch | Mosfet):
            raise ParameterError(
                f"switches: {name!r} is not a MOSFET element of {system.name!r}; accepted: "
                + ", ".join(
                    n for n, e in by_name.items() if isinstance(e, BidirectionalSwitch | Mosfet)
                )
            )

    def limited(e: Element) -> Element:
        if e.name not in switches:
            return e
        ratings = e.ratings.with_limit(saturation_current, saturation_resistance)
        if isinstance(e, BidirectionalSwitch):
            return BidirectionalSwitch(e.name, *e.nodes, e.gate, ratings)
        return Mosfet(e.name, *e.nodes, e.gate, ratings, polarity=e.polarity)

    circuit = Circuit([limited(e) for e in system.circuit.elements], ground=system.circuit.ground)
    return replace(system, circuit=circuit)


# -- gate tables ---------------------------------------------------------------------------
#: The three intervals of a PWM period, in the order a variant lays them from the period
#: start: ``short`` (D_r and D_d both on: dynamic braking, fraction min(D_d, D_r)),
#: ``regen`` (D_r only: regeneration, D_r − D_d) and ``open`` (neither, 1 − D_r).
MODES = ("short", "regen", "open")
_MIRROR = {"S1": "S2", "S2": "S1", "S3": "S4", "S4": "S3"}
_RUNS = {  # a gate's modes -> its window (start, stop) as names of the boundaries
    (): None,
    ("short",): ("0", "D_d"),
    ("regen",): ("D_d", "D_r"),
    ("open",): ("D_r", "1"),
    ("short", "regen"): ("0", "D_r"),
    ("regen", "open"): ("D_d", "1"),
    ("short", "regen", "open"): ("0", "1"),
}


@dataclass(frozen=True)
class GateTable:
    """One gate logic of the bridge: the gates on in each interval of the PWM period.

    The table is written for forward motion (A positive); reverse motion mirrors it
    (S1 <-> S2, S3 <-> S4). ``dynamic`` is the table used under the dynamic scheme
    (Scheme 1, D_r = 1), whose D_r-only interval is meant to be open; ``other`` serves
    the regenerative, hybrid and smooth schemes. Both fidelities read the gates from
    here: the switched engine as PWM windows, the averaged one as pattern fractions, so
    a variant's averaged model is derived, never written by hand.

    Parameters
    ----------
    name : str
        Name of the variant (``--gate-logic NAME``).
    description : str
        One line for ``cosim models``.
    damping_range : str
        The damping range the variant keeps and the one it loses.
    other, dynamic : mapping
        Mode (`MODES`) -> gates on during it, forward motion.
    nested : bool
        Gates are driven as plain duties (D_r, D_d: the carrier's alignment nests the D_d
        pulse inside the D_r one); otherwise each gate gets a `Window` laid from the
        period start in the order of `MODES` (whatever the carrier's alignment: a centred
        layout would split some gates' windows across the period boundary).
    mirror_dynamic : bool
        Mirror the ``dynamic`` table for reverse motion (the paper's logic does not:
        S1 stays closed and S2 is modulated either way).
    """

    name: str
    description: str
    damping_range: str
    other: Mapping[str, frozenset[str]]
    dynamic: Mapping[str, frozenset[str]]
    nested: bool = False
    mirror_dynamic: bool = True

    def __post_init__(self) -> None:
        for table in (self.other, self.dynamic):
            for g in _MIRROR:
                run = tuple(m for m in MODES if g in table.get(m, ()))
                if run not in _RUNS:
                    raise ValueError(
                        f"gate logic {self.name!r}: {g} is on in {run}, not one run of {MODES}"
                    )

    def modes(self, scheme: str, direction: int) -> dict[str, frozenset[str]]:
        """Gates on in each mode for ``scheme`` and shaft direction ±1."""
        table = self.dynamic if scheme == "dynamic" else self.other
        if direction >= 0 or (scheme == "dynamic" and not self.mirror_dynamic):
            return {m: frozenset(table.get(m, ())) for m in MODES}
        return {m: frozenset(_MIRROR[g] for g in table.get(m, ())) for m in MODES}

    @staticmethod
    def variant(name: str) -> GateTable:
        """The gate logic called ``name`` (`gate_table`; `System.with_gate_logic` asks here)."""
        return gate_table(name)

    def __call__(self, d_r: float, d_d: float, direction: int, scheme: str) -> dict[str, float]:
        """Gate duties (or windows) for duties ``D_r``, ``D_d`` [1]."""
        modes = self.modes(scheme, direction)
        symbolic = isinstance(d_r, sp.Basic) or isinstance(d_d, sp.Basic)
        if symbolic and not self.nested:
            raise ParameterError(
                f"gate logic {self.name!r} drives gates in windows after the period start, "
                "which the FMU runtime does not schedule yet; export with gate logic 'paper'"
            )
        # Nested duties are the carrier's own; laid windows keep D_d inside D_r.
        dd = d_d if symbolic or self.nested else min(d_d, d_r)
        bound = {"0": 0.0, "1": 1.0, "D_r": d_r, "D_d": dd}
        out: dict[str, float] = {}
        for g in _MIRROR:
            run = _RUNS[tuple(m for m in MODES if g in modes[m])]
            if run is None:
                out[g] = 0.0
            elif run == ("0", "1"):
                out[g] = 1.0
            elif self.nested:
                if run[0] != "0":
                    raise ValueError(f"gate logic {self.name!r}: nested gates start at 0")
                out[g] = bound[run[1]]
            else:
                out[g] = Window(bound[run[0]], bound[run[1]])
        return out


def _gates(*names: str) -> frozenset[str]:
    return frozenset(names)


PAPER = GateTable(
    "paper",
    "the paper's logic: dynamic braking through S1+S2; under Scheme 1 S3, S4 open and S1 "
    "held closed (body diodes of S3/S4 then rectify into the load while S2 is off)",
    "all of [0, d3] at low PWM frequency; at high frequency S1's turn-off avalanches "
    "every period below u_r",
    other={"short": _gates("S1", "S2", "S4"), "regen": _gates("S1", "S4"), "open": _gates("S4")},
    dynamic={"short": _gates("S1", "S2"), "regen": _gates("S1")},
    nested=True,
    mirror_dynamic=False,
)
#: Dynamic braking through S3+S4 with S1, S2 open: the armature shorted away from the load.
_S34_SHORT = {"short": _gates("S3", "S4")}


def _undriven(rows: Mapping[str, frozenset[str]], gates: set[str]) -> dict[str, frozenset[str]]:
    """``rows`` with ``gates`` never driven."""
    return {m: on - gates for m, on in rows.items()}


def _without_open_interval(
    name: str, description: str, damping_range: str, *, closed: tuple[str, str]
) -> GateTable:
    """The paper's logic with no open interval (so no avalanche at any PWM frequency): its
    ``open`` mode closes the gates ``closed`` instead; dynamic braking through S3+S4."""
    other = {**PAPER.other, "open": _gates(*closed)}
    return GateTable(name, description, damping_range, other=other, dynamic=_S34_SHORT)


ISOLATED_DYNAMIC = GateTable(
    "isolated_dynamic",
    "dynamic braking shorts the armature through S3+S4 with S1, S2 open, so no "
    "body-diode path reaches the load",
    "the paper's [0, d3] at the paper's averaged damping; the off intervals still "
    "avalanche at high PWM frequency",
    other={**PAPER.other, **_S34_SHORT},
    dynamic=_S34_SHORT,
)
FREEWHEEL = _without_open_interval(
    "freewheel",
    "when S1 opens the armature current freewheels through S3+S4 (a short) instead of "
    "an avalanche clamp: no open interval, no avalanche at any PWM frequency",
    "keeps [d2, d3]; loses [0, d2): the D_r-off interval brakes dynamically, so below "
    "u_r the damping falls from d3 to d2 as u rises (d = D_r d2 + (1 - D_r) d3)",
    closed=("S3", "S4"),
)
REGEN_FLOOR = _without_open_interval(
    "regen_floor",
    "the regenerating switch never opens: below u_r the load stays connected, above it "
    "the paper's hybrid map (S2 shorts the armature); no open interval, no avalanche",
    "keeps [d2, d3] with d = d3 u above u_r; loses [0, d2): below u_r the damping is d2",
    closed=("S1", "S4"),
)
DIODE_S34 = GateTable(
    "diode_s34",
    "the paper's hardware: S3 and S4 are never driven and conduct through their body "
    "diodes only (one direction); otherwise the paper's logic",
    "the paper's ranges while the body diodes conduct; the load sees the armature "
    "current only once the back-EMF exceeds two diode drops (a dead zone in speed)",
    other=_undriven(PAPER.other, {"S3", "S4"}),
    dynamic=_undriven(PAPER.dynamic, {"S3", "S4"}),
    nested=PAPER.nested,
    mirror_dynamic=PAPER.mirror_dynamic,
)
#: The bridge's gate logics by name; ``paper`` is the default.
GATE_LOGICS: dict[str, GateTable] = {
    t.name: t for t in (PAPER, ISOLATED_DYNAMIC, FREEWHEEL, REGEN_FLOOR, DIODE_S34)
}


def gate_table(name: str) -> GateTable:
    """The gate logic called ``name`` (one of `GATE_LOGICS`)."""
    if name not in GATE_LOGICS:
        raise ParameterError(f"gate logic {name!r} is unknown; accepted: {', '.join(GATE_LOGICS)}")
    return GATE_LOGICS[name]


#: The paper's gate logic (the default of every system), as a callable
#: ``(D_r, D_d, direction, scheme) -> {gate: duty}``.
bridge_gate_logic = PAPER
