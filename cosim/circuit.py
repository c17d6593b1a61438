"""Netlists of circuit elements and their state-space assembly.

An element (resistor, MOSFET, DC motor, ...) expands into *branches*, the primitives this
module knows. Each branch joins two nodes and carries a current ``i`` from ``pos`` to
``neg`` through itself, with ``v = V(pos) - V(neg)``:

- ``resistive`` branches obey ``v = r * i + e`` (resistors, sources, PWL diodes and
  switches, back-EMF);
- ``inductor`` branches carry a state current, ``v = L di/dt``;
- ``capacitor`` branches carry a state voltage, ``i = C dv/dt``.

A switchable resistive branch has two conduction states (``off``, ``on``), each with its
own ``(r, e)``. Gate-controlled branches (MOSFET channels) follow their gate signal; diode
branches (body diodes, avalanche clamps, rectifiers) commute on their own: off -> on when
``v`` exceeds the threshold ``e_on``, on -> off when ``i`` falls below zero.

For every configuration (the on/off state of every switchable branch) the tableau
``M z = N x + E e`` over node voltages and branch currents ``z`` is solved once and
cached, giving every branch current and voltage as an affine function of the states and
sources, and the state derivatives. This is modified nodal analysis in its sparse-tableau
form; resistive networks are eliminated exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, Literal

import numpy as np
import sympy as sp

from cosim.errors import CircuitError

__all__ = ["Branch", "Element", "Circuit", "Configuration", "BranchKind", "Control", "Role"]

BranchKind = Literal["resistive", "inductor", "capacitor"]
Control = Literal["fixed", "gate", "diode"]
#: Ledger role of a branch: where its power is booked.
Role = Literal[
    "winding",
    "channel",
    "limiter",
    "body_diode",
    "avalanche",
    "diode",
    "load",
    "storage",
    "source",
    "emf",
    "inductance",
    "capacitance",
    "resistor",
]


@dataclass(frozen=True)
class Branch:
    """One primitive branch of a netlist.

    Parameters
    ----------
    name : str
        Unique name, ``"<element>[.<part>]"``.
    pos, neg : str
        Node names; the branch current flows from ``pos`` to ``neg`` [A].
    kind : {"resistive", "inductor", "capacitor"}
        Constitutive law (see module docstring).
    role : str
        Where the branch's power goes in the energy ledger.
    element : str
        Name of the element that owns this branch.
    control : {"fixed", "gate", "diode"}
        How the conduction state is chosen.
    resistance : tuple of sympy.Expr
        ``r`` per conduction state [Ω]: one entry for fixed branches, ``(off, on)``
        for switchable ones.
    emf : tuple of sympy.Expr
        ``e`` per conduction state [V]; may contain mechanical state symbols (back-EMF)
        or the time symbol ``t``.
    value : sympy.Expr or None
        Inductance [H] or capacitance [F] of dynamic branches.
    gate : str or None
        Name of the gate signal driving a ``"gate"`` branch.
    initial : sympy.Expr
        Initial state (inductor current [A] or capacitor voltage [V]).
    """

    name: str
    pos: str
    neg: str
    kind: BranchKind
    role: str
    element: str
    control: Control = "fixed"
    resistance: tuple[sp.Expr, ...] = (sp.Integer(0),)
    emf: tuple[sp.Expr, ...] = (sp.Integer(0),)
    value: sp.Expr | None = None
    gate: str | None = None
    initial: sp.Expr = sp.Integer(0)

    @property
    def switchable(self) -> bool:
        """Whether the branch has two conduction states."""
        return self.control != "fixed"

    @property
    def threshold(self) -> sp.Expr:
        """Voltage above which an off diode branch turns on [V]."""
        return self.emf[-1]


class Element:
    """Base class of circuit components.

    Subclasses validate their parameters at construction, then describe themselves by
    `branches` (their primitives, with symbolic values) and `parameters` (the named,
    unit-carrying values those symbols stand for). Parameter symbols are named
    ``"<element>.<parameter>"`` so that one system can hold several parts of a kind.
    """

    name: str
    #: A motor coupling the circuit to the mechanism's shaft (`System.motors`).
    is_motor: ClassVar[bool] = False

    def branches(self) -> list[Branch]:  # pragma: no cover - interface
        raise NotImplementedError

    def parameters(self) -> list:  # pragma: no cover - interface
        raise NotImplementedError

    def symbol(self, quantity: str) -> sp.Symbol:
        """The sympy symbol of one of this element's parameters."""
        return sp.Symbol(f"{self.name}.{quantity}", real=True)

    @property
    def terminals(self) -> tuple[str, ...]:
        """Node names this element connects to (for netlist checks)."""
        names: list[str] = []
        for b in self.branches():
            for n in (b.pos, b.neg):
                if n not in names:
                    names.append(n)
        return tuple(names)


@dataclass
class Configuration:
    """The solved tableau of one conduction configuration (numeric).

    ``z = G @ X + h`` gives node voltages then branch currents as affine functions of the
    full state ``X`` (electrical states, then mechanical states) for constant sources;
    ``dXe/dt = Ae @ X + be`` are the electrical state derivatives.
    """

    key: tuple[bool, ...]
    G: np.ndarray
    h: np.ndarray
    Ae: np.ndarray
    be: np.ndarray
    v_rows: np.ndarray  # (n_branch, n_z): v_b = v_rows @ z
    r: np.ndarray  # branch resistances in this configuration [Ω]
    e0: np.ndarray  # constant part of branch EMFs [V]
    emf_response: np.ndarray  # (n_z, n_branch): dz per volt of extra EMF in a branch


@dataclass
class Circuit:
    """A netlist: elements on named nodes, with one ground per connected part.

    Parameters
    ----------
    elements : list of Element
        The components.
    ground : tuple of str
        Reference nodes (0 V). Each connected part of the netlist needs one.

    Raises
    ------
    CircuitError
        On a floating node, a loop of voltage sources and capacitors, an inductor whose
        current some switch could cut with no path left, or duplicate names.
    """

    elements: list[Element]
    ground: tuple[str, ...] = ("0",)
    branches: list[Branch] = field(init=False)
    nodes: list[str] = field(init=False)

    def __post_init__(self) -> None:
        names = [e.name for e in self.elements]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise CircuitError(f"element names must be unique; repeated: {', '.join(dup)}")
        self.branches = [b for e in self.elements for b in e.branches()]
        bnames = [b.name for b in self.branches]
        dupb = sorted({n for n in bnames if bnames.count(n) > 1})
        if dupb:
            raise CircuitError(f"branch names must be unique; repeated: {', '.join(dupb)}")
        nodes: list[str] = []
        for b in self.branches:
            for n in (b.pos, b.neg):
                if n not in nodes:
                    nodes.append(n)
        self.nodes = nodes
        self._check_floating()
        self._check_voltage_loops()
        self._check_inductor_cutsets()
        self._check_cut_inductors()

    # -- structure -----------------------------------------------------------------
    @property
    def element_map(self) -> dict[str, Element]:
        """Elements by name."""
        return {e.name: e for e in self.elements}

    @property
    def free_nodes(self) -> list[str]:
        """Non-ground nodes, in netlist order (the tableau's voltage unknowns)."""
        return [n for n in self.nodes if n not in self.ground]

    @property
    def state_branches(self) -> list[Branch]:
        """Inductor and capacitor branches, whose current / voltage are states."""
        return [b for b in self.branches if b.kind != "resistive"]

    @property
    def switch_branches(self) -> list[Branch]:
        """Switchable branches (gate or diode), in netlist order."""
        return [b for b in self.branches if b.switchable]

    @property
    def gates(self) -> list[str]:
        """Names of the gate signals, in first-use order."""
        out: list[str] = []
        for b in self.branches:
            if b.control == "gate" and b.gate not in out:
                out.append(b.gate)  # type: ignore[arg-type]
        return out

    def _components(self, edges: list[tuple[str, str]]) -> dict[str, str]:
        parent = {n: n for n in self.nodes}

        def find(a: str) -> str:
            while parent[a] != a:
                parent[a] = parent[parent[a]]
                a = parent[a]
            return a

        for a, b in edges:
            ra, rb = find(a), find(b)
            if ra != rb:
                parent[ra] = rb
        return {n: find(n) for n in self.nodes}

    def _check_floating(self) -> None:
        count = {n: 0 for n in self.nodes}
        for b in self.branches:
            count[b.pos] += 1
            count[b.neg] += 1
        owners = {
            n: sorted({b.element for b in self.branches if n in (b.pos, b.neg)}) for n in count
        }
        for n, c in count.items():
            if c < 2 and n not in self.ground:
                raise CircuitError(
                    f"floating node {n!r}: only {', '.join(owners[n])} connects to it"
                )
        comp = self._components([(b.pos, b.neg) for b in self.branches])
        grounded = {comp[g] for g in self.ground if g in comp}
        for n in self.nodes:
            if comp[n] not in grounded:
                part = sorted({b.element for b in self.branches if comp[b.pos] == comp[n]})
                raise CircuitError(
                    f"floating node {n!r}: its part of the circuit ({', '.join(part)}) "
                    f"has no ground node (ground = {list(self.ground)})"
                )

    def _check_voltage_loops(self) -> None:
        # Branches that fix a voltage outright: ideal sources (r = 0 in every state) and
        # capacitors. A loop of them over-determines the loop voltage.
        parent: dict[str, str] = {}

        def find(a: str) -> str:
            parent.setdefault(a, a)
            while parent[a] != a:
                a = parent[a]
            return a

        forest: dict[str, list[tuple[str, Branch]]] = {}
        for b in self.branches:
            ideal = b.kind == "capacitor" or (
                b.kind == "resistive" and all(sp.simplify(r) == 0 for r in b.resistance)
            )
            if not ideal:
                continue
            ra, rb = find(b.pos), find(b.neg)
            if ra == rb:
                # Name just the loop: the forest path between the ends, plus this branch.
                prev: dict[str, tuple[str, Branch] | None] = {b.pos: None}
                queue = [b.pos]
                while queue:
                    node = queue.pop(0)
                    for other, br in forest.get(node, []):
                        if other not in prev:
                            prev[other] = (node, br)
                            queue.append(other)
                loop, node = [b.element], b.neg
                while prev.get(node) is not None:
                    node, br = prev[node]
                    loop.append(br.element)
                raise CircuitError(
                    "loop of voltage sources and capacitors: "
                    f"{', '.join(sorted(set(loop)))} (add a series resistance)"
                )
            forest.setdefault(b.pos, []).append((b.neg, b))
            forest.setdefault(b.neg, []).append((b.pos, b))
            parent[ra] = rb
        # Ground nodes are tied together through the reference: a source between two
        # grounds is also a loop.
        gs = [g for g in self.ground if g in parent]
        roots = [find(g) for g in gs]
        if len(set(roots)) < len(roots):
            raise CircuitError("a voltage source or capacitor joins two ground nodes directly")

    def _check_inductor_cutsets(self) -> None:
        # Nodes joined to the grounded rest only through inductors: KCL then ties those
        # inductor currents together, so they cannot all be states (an inductor cut-set).
        # Blocking switches count as paths (their leakage), so this holds in every
        # configuration.
        edges = [(b.pos, b.neg) for b in self.branches if b.kind != "inductor"]
        edges += [(self.ground[0], g) for g in self.ground[1:]]
        comp = self._components(edges)
        grounded = {comp[g] for g in self.ground if g in comp}
        for part in sorted({comp[n] for n in self.nodes} - grounded):
            nodes = sorted(n for n in self.nodes if comp[n] == part)
            crossing = sorted(
                {
                    b.element
                    for b in self.branches
                    if b.kind == "inductor" and (comp[b.pos] == part) != (comp[b.neg] == part)
                }
            )
            raise CircuitError(
                f"inductors {', '.join(crossing)} form a cut-set: node(s) {', '.join(nodes)} "
                "reach the rest of the circuit only through them, so their currents cannot "
                "be independent (add a resistor or capacitor there)"
            )

    def _check_cut_inductors(self) -> None:
        # For every inductor and both current directions there must be a way back that
        # no gate can open: resistors, sources, windings both ways; diodes and clamps in
        # their forward direction only.
        adj: dict[str, list[tuple[str, str]]] = {n: [] for n in self.nodes}
        for b in self.branches:
            if b.control == "gate":
                continue
            adj[b.pos].append((b.neg, b.name))
            if b.control != "diode":
                adj[b.neg].append((b.pos, b.name))
        for ind in (b for b in self.branches if b.kind == "inductor"):
            for start, goal in ((ind.neg, ind.pos), (ind.pos, ind.neg)):
                seen = {start}
                stack = [start]
                found = False
                while stack and not found:
                    n = stack.pop()
                    for m, bname in adj[n]:
                        if bname == ind.name or m in seen:
                            continue
                        if m == goal:
                            found = True
                            break
                        seen.add(m)
                        stack.append(m)
                if not found:
                    gated = sorted({b.element for b in self.branches if b.control == "gate"})
                    raise CircuitError(
                        f"inductor {ind.name!r}: when the switches ({', '.join(gated) or 'none'}) "
                        "open, its current has no path (add a diode, clamp or resistor)"
                    )

    # -- numeric assembly ------------------------------------------------------------
    def compile(
        self,
        values: dict[sp.Symbol, float],
        mech_symbols: list[sp.Symbol],
        template: CircuitTemplate | None = None,
    ) -> CompiledCircuit:
        """Substitute parameter values and return the numeric, cached assembler.

        ``template``: the circuit's `CircuitTemplate` compiled before (for the same
        symbols), so that new parameter values cost no symbolic work.
        """
        return CompiledCircuit(self, values, mech_symbols, template)


class CircuitTemplate:
    """The parameter-dependent numbers of a circuit as one function of the parameters.

    Built once per circuit (the symbolic work: EMFs split into their parts linear in the
    mechanical states and a constant, checks of linearity and time dependence), then
    `tables` evaluates resistances, EMFs, couplings, inductances / capacitances and
    initial states for any values of the same parameters.

    Parameters
    ----------
    circuit : Circuit
        The netlist.
    values : dict
        Parameter symbol -> value; entries whose value is a symbol (a motor's speed
        standing for the shaft's) are renames applied to the expressions.
    mech_symbols : list of sympy.Symbol
        The mechanical states the EMFs may depend on (linearly).
    """

    def __init__(
        self, circuit: Circuit, values: dict[sp.Symbol, object], mech_symbols: list[sp.Symbol]
    ) -> None:
        renames = {k: v for k, v in values.items() if isinstance(v, sp.Basic)}
        self.params = [k for k in values if k not in renames]
        known = set(self.params)
        t = sp.Symbol("t", real=True)
        br = circuit.branches
        nb, nm = len(br), len(mech_symbols)

        def expr(e: object, what: str, allowed: set = known) -> sp.Expr:
            e = sp.sympify(e).xreplace(renames)
            unknown = e.free_symbols - allowed
            if unknown:
                raise CircuitError(f"{what}: unknown symbols {sorted(map(str, unknown))}")
            return e

        r = [[sp.Integer(0)] * 2 for _ in range(nb)]
        e0 = [[sp.Integer(0)] * 2 for _ in range(nb)]
        K = [[sp.Integer(0)] * nm for _ in range(nb)]
        self.e_time: dict[int, sp.Expr] = {}
        mech = set(mech_symbols)
        for k, b in enumerate(br):
            if b.kind != "resistive":
                continue
            for s in range(2):
                idx = min(s, len(b.resistance) - 1)
                r[k][s] = expr(b.resistance[idx], f"{b.name} resistance")
                e = expr(b.emf[idx], f"{b.name} EMF", known | mech | {t})
                lin = [sp.diff(e, m) for m in mech_symbols]
                rest = sp.expand(e - sum(c * m for c, m in zip(lin, mech_symbols, strict=True)))
                if any(c.free_symbols & (mech | {t}) for c in lin):
                    raise CircuitError(f"{b.name}: EMF must be linear in the mechanical states")
                for j, c in enumerate(lin):
                    K[k][j] = c
                if t in rest.free_symbols:
                    self.e_time[k] = rest
                else:
                    e0[k][s] = rest
        states = circuit.state_branches
        dyn = [expr(b.value, f"{b.name} value") for b in states]  # type: ignore[arg-type]
        init = [expr(b.initial, f"{b.name} initial") for b in states]
        self._fn = sp.lambdify([self.params], [r, e0, K, dyn, init], "numpy", cse=True)
        self.e_time_fns = {
            k: sp.lambdify([t, self.params], e, "numpy") for k, e in self.e_time.items()
        }
        self.shape = (nb, nm, len(states))

    def tables(self, values: dict[sp.Symbol, object]) -> dict[str, np.ndarray]:
        """``r``, ``e`` (per branch and conduction state), ``K``, ``dyn``, ``initial``, ``p``."""
        nb, nm, ns = self.shape
        p = [float(values[s]) for s in self.params]  # type: ignore[arg-type]
        r, e0, K, dyn, init = self._fn(p)

        def arr(x, shape):
            return np.array(x, dtype=float).reshape(shape)

        return {
            "r": arr(r, (nb, 2)),
            "e": arr(e0, (nb, 2)),
            "K": arr(K, (nb, nm)),
            "dyn": arr(dyn, (ns,)),
            "initial": arr(init, (ns,)),
            "p": p,
        }


class CompiledCircuit:
    """Numeric tableau of a circuit with parameter values fixed; caches configurations."""

    def __init__(
        self,
        circuit: Circuit,
        values: dict[sp.Symbol, float],
        mech_symbols: list[sp.Symbol],
        template: CircuitTemplate | None = None,
    ) -> None:
        self.circuit = circuit
        br = circuit.branches
        self.branch_names = [b.name for b in br]
        self.node_names = circuit.free_nodes
        node_index = {n: k for k, n in enumerate(self.node_names)}
        nb, nv = len(br), len(self.node_names)
        self.nb, self.nv = nb, nv
        inc = np.zeros((nb, nv))
        for k, b in enumerate(br):
            if b.pos in node_index:
                inc[k, node_index[b.pos]] += 1.0
            if b.neg in node_index:
                inc[k, node_index[b.neg]] -= 1.0
        self.inc = inc
        self.states = circuit.state_branches
        self.n_states = len(self.states)
        self.n_mech = len(mech_symbols)
        self.switch_index = [k for k, b in enumerate(br) if b.switchable]
        self.diode_index = [k for k, b in enumerate(br) if b.control == "diode"]
        self.gate_index = [k for k, b in enumerate(br) if b.control == "gate"]
        self.gate_of = [br[k].gate for k in self.gate_index]
        if template is None:
            template = CircuitTemplate(circuit, values, mech_symbols)
        self.template = template
        tables = template.tables(values)
        self.r_states, self.e_states, self.K = tables["r"], tables["e"], tables["K"]
        self.dyn_values, self.initial_states = tables["dyn"], tables["initial"]
        self.time_dependent = bool(template.e_time)
        self.e_time = template.e_time
        self._p = tables["p"]
        self.state_branch_index = [br.index(b) for b in self.states]
        self._cache: dict[tuple[bool, ...], Configuration] = {}

    def source_emf_at(self, time: float) -> np.ndarray:
        """Time-dependent EMF parts at one instant [V] (zeros when none)."""
        out = np.zeros(self.nb)
        for k, fn in self.template.e_time_fns.items():
            out[k] = float(fn(time, self._p))
        return out

    def configuration(self, key: tuple[bool, ...]) -> Configuration:
        """The solved tableau for one on/off pattern of the switchable branches."""
        cfg = self._cache.get(key)
        if cfg is None:
            cfg = self._solve(key)
            self._cache[key] = cfg
        return cfg

    @property
    def cache_size(self) -> int:
        """Number of configurations met so far."""
        return len(self._cache)

    def _solve(self, key: tuple[bool, ...]) -> Configuration:
        br = self.circuit.branches
        nb, nv, ns, nm = self.nb, self.nv, self.n_states, self.n_mech
        state_on = np.zeros(nb, dtype=int)
        for k, on in zip(self.switch_index, key, strict=True):
            state_on[k] = 1 if on else 0
        r = self.r_states[np.arange(nb), state_on]
        e0 = self.e_states[np.arange(nb), state_on]
        nz = nv + nb
        M = np.zeros((nz, nz))
        Nx = np.zeros((nz, ns + nm))
        rhs0 = np.zeros(nz)
        M[:nv, nv:] = self.inc.T  # KCL at every free node
        state_pos = {bk: j for j, bk in enumerate(self.state_branch_index)}
        for k, b in enumerate(br):
            row = nv + k
            if b.kind == "resistive":
                M[row, :nv] = self.inc[k]
                M[row, nv + k] = -r[k]
                rhs0[row] = e0[k]
                Nx[row, ns:] = self.K[k]
            elif b.kind == "inductor":
                M[row, nv + k] = 1.0
                Nx[row, state_pos[k]] = 1.0
            else:  # capacitor
                M[row, :nv] = self.inc[k]
                Nx[row, state_pos[k]] = 1.0
        try:
            lu_inv = np.linalg.inv(M)
            if not np.all(np.isfinite(lu_inv)) or np.linalg.cond(M) > 1e15:
                raise np.linalg.LinAlgError
        except np.linalg.LinAlgError:
            on = [br[k].name for k, s in zip(self.switch_index, key, strict=True) if s]
            raise CircuitError(
                "the circuit equations are singular in the configuration with "
                f"{', '.join(on) or 'every switch'} on (check for cut inductors or "
                "voltage loops)"
            ) from None
        G = lu_inv @ Nx
        h = lu_inv @ rhs0
        v_rows = np.zeros((nb, nz))
        v_rows[:, :nv] = self.inc
        Ae = np.zeros((ns, ns + nm))
        be = np.zeros(ns)
        for j, k in enumerate(self.state_branch_index):
            if br[k].kind == "inductor":
                Ae[j] = v_rows[k] @ G / self.dyn_values[j]
                be[j] = v_rows[k] @ h / self.dyn_values[j]
            else:
                Ae[j] = G[nv + k] / self.dyn_values[j]
                be[j] = h[nv + k] / self.dyn_values[j]
        resistive = np.array([b.kind == "resistive" for b in br])
        emf_response = lu_inv[:, nv:] * resistive[None, :]
        return Configuration(key, G, h, Ae, be, v_rows, r, e0, emf_response)
