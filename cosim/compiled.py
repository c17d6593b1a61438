"""A system compiled to numbers: the one place both engines read equations from.

The full state is ``X = [electrical states..., mechanical states...]``: inductor currents
[A] and capacitor voltages [V] of the circuit, then the mechanism's states. The circuit
part comes from `cosim.circuit.CompiledCircuit`; the shaft equation adds every motor's
torque, reflected inertia and friction to the mechanism's own.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import sympy as sp

from cosim.circuit import CircuitTemplate, CompiledCircuit, Configuration
from cosim.mechanism import shaft_equation
from cosim.output import save_cache
from cosim.system import System

__all__ = ["CompiledSystem", "Topology", "compile_system", "compile_count", "topology_of"]


@dataclass(frozen=True)
class MotorCoupling:
    """Where one motor's current sits and how it turns into shaft torque."""

    name: str
    z_index: int  # index of the armature current in the tableau solution z
    state_index: int  # index of the armature current in X
    torque_per_amp: float  # n k_t (/η or ·η) [N·m/A]
    emf_per_speed: float  # n k_b [V·s/rad]
    inertia: float  # reflected inertia [kg·m²]
    coulomb: float  # reflected Coulomb friction [N·m]
    viscous: float  # reflected viscous friction [N·m·s/rad]


#: Topologies compiled in this process (the symbolic work, done once per topology).
COMPILATIONS = 0


def compile_count() -> int:
    """How many topologies this process has compiled symbolically (see `Topology`)."""
    return COMPILATIONS


class Topology:
    """The symbolic part of a system, compiled once: every equation a function of ``p``.

    Parameters stay symbols: each lambdified function takes the parameter vector ``p``
    (values in `params` order) as its last argument, so a system that differs only in
    parameter values (`System.with_parameters`: f_pwm, R_l, gear ratio, inertia, ...)
    reuses every table here and costs one evaluation of them (`CompiledSystem`).
    """

    def __init__(self, system: System) -> None:
        global COMPILATIONS
        COMPILATIONS += 1
        values = system.values
        mech = system.mechanism
        shaft = mech.shaft_speed
        self.params = list(values)
        P = self.params
        renames = {m.speed: shaft for m in system.motors}
        self.renames = renames
        self.circuit = CircuitTemplate(system.circuit, {**values, **renames}, list(mech.states))
        motors = system.motors
        self.coupling_fn = sp.lambdify(
            [P],
            [
                [m.torque(1), m.n * m.k, m.reflected_inertia(), m.n * m.tau_c, m.n**2 * m.b]
                for m in motors
            ],
            "numpy",
        )
        i_syms = [sp.Symbol(f"__i_{m.name}", real=True) for m in motors]
        direction = mech.direction
        accel, inertia_expr = shaft_equation(mech, motors, i_syms, shaft, direction)
        self.inertia_fn = sp.lambdify([P], inertia_expr, "numpy")
        self.input_symbols = [i.symbol for i in mech.inputs]
        rhs = [
            sp.sympify(accel if s == shaft else mech.rhs[s]).xreplace(renames) for s in mech.states
        ]
        self.rhs = rhs
        xm = list(mech.states)
        U = self.input_symbols
        args = [xm, i_syms, U, direction, P]
        self.mech_rhs = sp.lambdify(args, rhs, "numpy", cse=True)
        jx = sp.Matrix(rhs).jacobian(xm)
        ji = sp.Matrix(rhs).jacobian(i_syms) if i_syms else sp.zeros(len(rhs), 0)
        self.mech_affine = not (jx.free_symbols & set(xm)) and not (ji.free_symbols & set(xm))
        # States the mechanics are nonlinear in (they appear in the Jacobian): only their
        # drift makes a local linearisation stale.
        dep = jx.free_symbols | ji.free_symbols
        self.nonlinear_states = [j for j, x in enumerate(xm) if x in dep]
        # Jacobians at any state, for local linearisation of nonlinear mechanics.
        self.mech_jx_at = sp.lambdify(args, jx, "numpy", cse=True)
        self.mech_ji_at = sp.lambdify(args, ji, "numpy", cse=True)
        self.mech_jx = sp.lambdify([U, direction, P], jx, "numpy")
        self.mech_ji = sp.lambdify([U, direction, P], ji, "numpy")
        zero = {s: 0 for s in xm + i_syms}
        self.mech_b = sp.lambdify([U, direction, P], [e.subs(zero) for e in rhs], "numpy")
        # Ledger terms of the mechanism (plus motor friction) as functions of the state.
        pw = {f"{mech.name}.{k}": sp.sympify(v) for k, v in mech.work.items()}
        ds = {f"{mech.name}.{k}": sp.sympify(v) for k, v in mech.dissipation.items()}
        for m in motors:
            ds[f"{m.name}.friction"] = sp.sympify(m.friction_torque(shaft, direction)) * shaft
        st = {f"{mech.name}.{k}": sp.sympify(v) for k, v in mech.stored.items()}
        j_motors = sum((m.reflected_inertia() for m in motors), sp.Integer(0))
        st[f"{mech.name}.motor_inertia"] = j_motors * shaft**2 / 2
        self.work, self.dissipation, self.stored = pw, ds, st
        margs = [xm, U, direction, P]
        pexprs = list(pw.values()) + list(ds.values())
        self.mech_power = sp.lambdify(margs, pexprs, "numpy")
        self.mech_energy = sp.lambdify(margs, list(st.values()), "numpy")
        # Quadratic forms of the mechanical powers for the exact propagator.
        self.mech_quad = []
        for e in pexprs:
            e = sp.expand(e)
            H = sp.hessian(e, xm) / 2
            g = sp.Matrix([sp.diff(e, s) for s in xm]).subs(zero)
            c0 = e.subs(zero)
            self.mech_quad.append(sp.lambdify([U, direction, P], [H, g, c0], "numpy"))
        # Gradients and Hessians of the mechanical powers at any state (second-order
        # Taylor forms for the linearised propagator).
        self.mech_power_taylor = sp.lambdify(
            margs,
            [[sp.Matrix([e]).jacobian(xm), sp.hessian(e, xm)] for e in pexprs],
            "numpy",
            cse=True,
        )
        self.signals = {
            f"{mech.name}.{k}": (sp.sympify(v[0]), v[1]) for k, v in mech.signals.items()
        }
        self.mech_signals = sp.lambdify(margs, [v[0] for v in self.signals.values()], "numpy")

    def fits(self, system: System) -> bool:
        """Whether ``system`` has this topology's parameters (its values may differ)."""
        return list(system.values) == self.params


_TOPOLOGIES: dict[str, Topology] = {}

#: Smallest inductance of a circuit state [H]. Below it a winding's current settles
#: within femtoseconds (L/R), faster than commutations can be told apart (events closer
#: than 1e-9 of a PWM period pile up): the test rig's damper winding at 1e-15 H chatters
#: at 490 Hz and 20 kHz, at 1e-14 H it runs and closes its ledger to 5e-10; the floor
#: keeps two decades above that. So small an inductance is a resistive branch.
MIN_INDUCTANCE = 1e-12


def _check_inductances(name: str, cc: CompiledCircuit) -> None:
    """`ParameterError` (one line, naming the parameter and why) for an inductor state
    below `MIN_INDUCTANCE`."""
    for branch, value in zip(cc.states, cc.dyn_values, strict=True):
        if branch.kind == "inductor" and not value >= MIN_INDUCTANCE:
            from cosim.errors import ParameterError

            what = branch.value if isinstance(branch.value, sp.Symbol) else branch.name
            raise ParameterError(
                f"{what} = {value:g} H is below {MIN_INDUCTANCE:g} H ({name}): its current "
                "would settle faster than commutations can be resolved; model so small an "
                "inductance as a resistive branch"
            )


def topology_key(system: System) -> str:
    """Content hash of what a `Topology` is compiled from: the circuit and mechanism
    objects (pickled, so a system built again by its factory has the same key), the
    parameter names, the sympy version and the library's sources."""
    import hashlib
    import io
    import pickle

    buf = io.BytesIO()
    pickler = pickle.Pickler(buf, protocol=4)
    pickler.fast = True  # no memo: equal content pickles equally whatever shares objects
    pickler.dump((system.circuit, system.mechanism))
    names = "|".join(str(s) for s in system.values)
    # The library's version is in its sources, which `_code_tag` hashes.
    tag = f"{names}|{sp.__version__}|{_code_tag()}".encode()
    return hashlib.sha256(buf.getvalue() + tag).hexdigest()[:24]


@functools.cache
def _code_tag() -> str:
    """Hash of the library's sources (the equations come from code, e.g. a motor's
    torque method, that a pickle of the objects does not contain): an edited library
    never loads a topology cached by another version of it."""
    import hashlib
    import importlib.util
    from pathlib import Path

    # The model library's folder is found, not imported: the core imports no model.
    models = importlib.util.find_spec("cosim.models")
    roots = {Path(__file__).resolve().parent}
    roots.update(Path(p).resolve() for p in models.submodule_search_locations or ())
    h = hashlib.sha256()
    # Sorted, not a set: a set's order follows the per-process string hash seed, and
    # the key must be the same in every process.
    for root in sorted(roots):
        for path in sorted(root.rglob("*.py")):
            h.update(path.read_bytes())
    return h.hexdigest()[:16]


def topology_of(system: System) -> Topology:
    """The compiled `Topology` of ``system``, shared by every system of the same content
    (`topology_key`): the systems `System.with_parameters` makes, or a factory's; kept
    on disk too (`cosim.codegen.cache_dir`), so another process loads it."""
    try:
        key = topology_key(system)
    except Exception:  # something unpicklable in a user's model: no sharing
        return Topology(system)
    topo = _TOPOLOGIES.get(key)
    if topo is None or not topo.fits(system):
        topo = _load_topology(key)
        if topo is None or not topo.fits(system):
            topo = Topology(system)
            _save_topology(key, topo)
        _TOPOLOGIES[key] = topo
    return topo


# -- the disk cache: lambdified functions kept as their generated source ---------------
_FN = "__lambdified_source__"


def _encode(obj):
    """``obj`` with every lambdified function replaced by its source (for pickling)."""
    import inspect

    if callable(obj) and getattr(obj, "__name__", "") == "_lambdifygenerated":
        return (_FN, inspect.getsource(obj))
    if isinstance(obj, dict):
        return {k: _encode(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_encode(v) for v in obj]
    return obj


def _decode(obj, namespace: dict):
    if isinstance(obj, tuple) and len(obj) == 2 and obj[0] == _FN:
        scope = dict(namespace)
        exec(obj[1], scope)  # noqa: S102 - source sympy generated, from our own cache
        return scope["_lambdifygenerated"]
    if isinstance(obj, dict):
        return {k: _decode(v, namespace) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_decode(v, namespace) for v in obj]
    return obj


def _global_names(obj) -> set[str]:
    """Global names read by the lambdified sources in ``obj`` (as `_encode` left it)."""
    if isinstance(obj, tuple) and len(obj) == 2 and obj[0] == _FN:
        names: set[str] = set()
        todo = [compile(obj[1], "<lambdified>", "exec")]
        while todo:
            code = todo.pop()
            names.update(code.co_names)
            todo.extend(c for c in code.co_consts if hasattr(c, "co_names"))
        return names
    if isinstance(obj, dict):
        obj = list(obj.values())
    if isinstance(obj, list):
        return set().union(*(_global_names(v) for v in obj))
    return set()


def _numpy_namespace(state) -> dict:
    """The namespace the cached sources need: numpy's loaded names when they suffice.

    sympy's own "numpy" namespace runs ``from numpy import *``, which imports numpy's
    lazy submodules (testing, f2py, random: a third of a second), although the
    generated code reads only a few numpy functions. Same objects either way.
    """
    import builtins

    cheap = {k: v for k, v in vars(np).items() if not k.startswith("_")}
    cheap.update(numpy=np, builtins=builtins, range=range, I=1j)
    needed = _global_names(state) - {"_lambdifygenerated"}
    if needed <= cheap.keys() | vars(builtins).keys():
        return cheap
    return sp.lambdify([], 0, "numpy").__globals__


def _cache_file(key: str):
    from cosim.codegen import cache_dir

    return cache_dir() / f"topology-{key}.pkl"


def _save_topology(key: str, topo: Topology) -> None:
    """Write ``topo`` to the disk cache (atomically; silently skipped if impossible)."""
    try:
        state = {
            "topology": _encode(dict(vars(topo))),
            "circuit": _encode(dict(vars(topo.circuit))),
        }
        state["topology"].pop("circuit")
    except Exception:  # noqa: S110 - a topology that cannot be encoded is only slower
        return
    save_cache(_cache_file(key), state)


def _load_topology(key: str) -> Topology | None:
    """The cached `Topology` of ``key``, or ``None`` (absent, stale or unreadable)."""
    import pickle

    target = _cache_file(key)
    if not target.exists():
        return None
    try:
        with open(target, "rb") as f:
            state = pickle.load(f)  # noqa: S301 - our own cache, keyed by content
        namespace = _numpy_namespace(state)
        topo = Topology.__new__(Topology)
        vars(topo).update(_decode(state["topology"], namespace))
        circuit = CircuitTemplate.__new__(CircuitTemplate)
        vars(circuit).update(_decode(state["circuit"], namespace))
        topo.circuit = circuit
        return topo
    except Exception:
        return None


class CompiledSystem:
    """Numeric form of a `System`, with per-configuration caches.

    Parameters
    ----------
    system : System
        The system to compile (parameter values taken from ``system.values``).
    topology : Topology, optional
        Its compiled topology (default: `topology_of`), evaluated at the system's
        parameter vector: no symbolic work.
    """

    def __init__(self, system: System, topology: Topology | None = None) -> None:
        topo = topology or topology_of(system)
        self.topology = topo
        self.system = system
        values = system.values
        self.p = [float(values[s]) for s in topo.params]
        self._numbers = {s: sp.Float(v) for s, v in zip(topo.params, self.p, strict=True)}
        mech = system.mechanism
        self.mech = mech
        shaft = mech.shaft_speed
        self.circuit: CompiledCircuit = system.circuit.compile(
            {**values, **topo.renames}, list(mech.states), topo.circuit
        )
        cc = self.circuit
        self.ns, self.nm = cc.n_states, len(mech.states)
        self.n = self.ns + self.nm
        self.state_names = [self._state_signal(b) for b in cc.states] + [
            str(s) for s in mech.states
        ]
        self.state_units = ["A" if b.kind == "inductor" else "V" for b in cc.states] + [
            mech.units[s] for s in mech.states
        ]
        self.shaft_index = self.ns + mech.states.index(shaft)
        self.couplings: list[MotorCoupling] = []
        for m, nums in zip(system.motors, topo.coupling_fn(self.p), strict=True):
            k = cc.branch_names.index(m.current_branch)
            j = cc.state_branch_index.index(k)
            self.couplings.append(MotorCoupling(m.name, cc.nv + k, j, *map(float, nums)))
        self.direction = mech.direction
        self.inertia = float(topo.inertia_fn(self.p))
        if not self.inertia > 0.0:
            from cosim.errors import ParameterError

            raise ParameterError(
                f"{system.name}: the shaft has zero inertia (mechanism and motors); "
                "accepted: > 0 kg·m²"
            )
        _check_inductances(system.name, cc)
        self.input_symbols = topo.input_symbols
        self.mech_affine = topo.mech_affine
        self.nonlinear_states = [self.ns + j for j in topo.nonlinear_states]
        P = self.p
        self._mech_rhs = lambda xm, i, u, d: topo.mech_rhs(xm, i, u, d, P)
        self._mech_jx_at = lambda xm, i, u, d: topo.mech_jx_at(xm, i, u, d, P)
        self._mech_ji_at = lambda xm, i, u, d: topo.mech_ji_at(xm, i, u, d, P)
        self._mech_jx = lambda u, d: topo.mech_jx(u, d, P)
        self._mech_ji = lambda u, d: topo.mech_ji(u, d, P)
        self._mech_b = lambda u, d: topo.mech_b(u, d, P)
        self._mech_power = lambda xm, u, d: topo.mech_power(xm, u, d, P)
        self._mech_energy = lambda xm, u, d: topo.mech_energy(xm, u, d, P)
        self._mech_quad = [lambda u, d, fn=fn: fn(u, d, P) for fn in topo.mech_quad]
        self._mech_power_taylor = lambda xm, u, d: topo.mech_power_taylor(xm, u, d, P)
        self._mech_signals = lambda xm, u, d: topo.mech_signals(xm, u, d, P)
        self.mech_power_names = list(topo.work) + list(topo.dissipation)
        self.mech_power_kinds = ["work"] * len(topo.work) + ["dissipation"] * len(topo.dissipation)
        cc_init = cc.initial_states
        self.x0 = np.concatenate([cc_init, [float(mech.initial.get(s, 0.0)) for s in mech.states]])
        self.diode_count = len(cc.diode_index)
        self.gate_names = cc.gate_of
        self.storage_element = system.damper.storage
        self.role_of = [b.role for b in system.circuit.branches]
        self.element_of = [b.element for b in system.circuit.branches]

    # -- the equations with this system's numbers (sympy, for derivations) ------------
    def _num(self, e: sp.Expr) -> sp.Expr:
        return sp.sympify(e).xreplace(self._numbers)

    @functools.cached_property
    def mech_rhs_exprs(self) -> list[sp.Expr]:
        """Mechanical state derivatives (motor currents ``__i_<motor>``, ``direction``)."""
        return [self._num(e) for e in self.topology.rhs]

    @functools.cached_property
    def mech_work(self) -> dict[str, sp.Expr]:
        """Mechanical work-in powers [W] by name."""
        return {k: self._num(v) for k, v in self.topology.work.items()}

    @functools.cached_property
    def mech_dissipation(self) -> dict[str, sp.Expr]:
        """Mechanical dissipation powers [W] by name (motor friction included)."""
        return {k: self._num(v) for k, v in self.topology.dissipation.items()}

    @functools.cached_property
    def mech_stored(self) -> dict[str, sp.Expr]:
        """Stored mechanical energies [J] by name."""
        return {k: self._num(v) for k, v in self.topology.stored.items()}

    @functools.cached_property
    def signals(self) -> dict[str, tuple[sp.Expr, str]]:
        """Mechanism signals: name -> (expression, unit)."""
        return {k: (self._num(e), u) for k, (e, u) in self.topology.signals.items()}

    @staticmethod
    def _state_signal(branch) -> str:
        if branch.kind == "inductor":
            base = branch.element if branch.name.endswith(".inductance") else branch.name
            return f"{base}.i"
        base = branch.element if branch.name.endswith(".cell") else branch.name
        return f"{base}.v"

    # -- inputs --------------------------------------------------------------------
    def input_vector(self, inputs: dict[str, float]) -> np.ndarray:
        """Mechanism input values in declaration order."""
        return np.array([float(inputs[i.name]) for i in self.mech.inputs])

    # -- circuit configuration ------------------------------------------------------
    def key(self, gates: dict[str, bool], diodes: tuple[bool, ...]) -> tuple[bool, ...]:
        """Configuration key (switchable branches in netlist order) from gate and diode states."""
        cc = self.circuit
        out = []
        d = iter(diodes)
        for k in cc.switch_index:
            b = cc.circuit.branches[k]
            out.append(bool(gates[b.gate]) if b.control == "gate" else next(d))
        return tuple(out)

    # -- mechanics -----------------------------------------------------------------
    def mech_rhs(self, xm: np.ndarray, currents: np.ndarray, u: np.ndarray, direction: float):
        """Mechanical state derivatives (at one state: 1-D arrays in, Python floats to the
        generated code, see `mech_linearized`)."""
        return np.asarray(
            self._mech_rhs(_floats(xm), _floats(currents), _floats(u), direction), dtype=float
        )

    def mech_linear(self, u: np.ndarray, direction: float):
        """``(J_x, J_i, b)`` with ``dxm/dt = J_x xm + J_i i_motors + b`` (affine mechanisms)."""
        # "+ 0.0": a parameter that is zero (no viscous friction) leaves -0.0 in the
        # products; the modal decomposition of a (nearly) defective matrix is sensitive
        # to its sign, so the entries are the ones substituted values give.
        jx = np.asarray(self._mech_jx(u, direction), dtype=float).reshape(self.nm, self.nm)
        ji = np.asarray(self._mech_ji(u, direction), dtype=float).reshape(self.nm, -1)
        b = np.asarray(self._mech_b(u, direction), dtype=float).reshape(self.nm)
        return jx + 0.0, ji + 0.0, b + 0.0

    def mech_powers(self, xm: np.ndarray, u: np.ndarray, direction: float) -> np.ndarray:
        """Mechanical work-in and dissipation powers [W] (names: ``mech_power_names``)."""
        return np.asarray(self._mech_power(xm, u, direction), dtype=float)

    def mech_power_quadratics(self, u: np.ndarray, direction: float):
        """Each mechanical power as ``(H, g, c)``: ``p = xmᵀ H xm + g·xm + c``."""
        out = []
        for fn in self._mech_quad:
            H, g, c = fn(u, direction)
            out.append(
                (
                    np.asarray(H, dtype=float).reshape(self.nm, self.nm),
                    np.asarray(g, dtype=float).reshape(self.nm),
                    float(c),
                )
            )
        return out

    def mech_energies(self, xm: np.ndarray, u: np.ndarray, direction: float) -> np.ndarray:
        """Stored mechanical energies [J]."""
        return np.asarray(self._mech_energy(xm, u, direction), dtype=float)

    def stored_electrical(self, X: np.ndarray) -> np.ndarray:
        """Energy in each inductor and capacitor [J]."""
        v = self.circuit.dyn_values
        return 0.5 * v * X[: self.ns] ** 2

    def full_matrices(self, cfg: Configuration, u: np.ndarray, direction: float):
        """``(A, b)`` of ``dX/dt = A X + b`` in one configuration (affine systems)."""
        ns, n = self.ns, self.n
        A = np.zeros((n, n))
        b = np.zeros(n)
        A[:ns] = cfg.Ae
        b[:ns] = cfg.be
        jx, ji, bm = self.mech_linear(u, direction)
        A[ns:, ns:] = jx
        for col, c in enumerate(self.couplings):
            A[ns:, c.state_index] += ji[:, col]
        b[ns:] = bm
        return A, b

    def linearized_matrices(
        self, cfg: Configuration, u: np.ndarray, direction: float, X: np.ndarray
    ):
        """``(A, b)`` of the first-order Taylor form of ``dX/dt`` about the state ``X``.

        Exact for the circuit (always affine); the mechanism's equations are linearised
        about ``X`` (exponential Rosenbrock-Euler when ``X`` is each segment's start).
        """
        ns, n = self.ns, self.n
        A = np.zeros((n, n))
        b = np.zeros(n)
        A[:ns], b[:ns] = cfg.Ae, cfg.be
        A[ns:], b[ns:] = self.mech_linearized(u, direction, X)
        return A, b

    def mech_linearized(self, u: np.ndarray, direction: float, X: np.ndarray):
        """Mechanical rows ``(A_m, b_m)`` of `linearized_matrices` about the state ``X``.

        The same in every circuit configuration: ``dxm/dt ≈ A_m X + b_m`` [SI].
        """
        ns = self.ns
        xm, i = X[ns:], self.motor_currents(X)
        # Python floats in: the generated code's scalar arithmetic runs on floats, not
        # NumPy scalars (several times faster at one state).
        args = (xm.tolist(), i.tolist(), u.tolist(), direction)
        jx = (
            np.asarray(self._mech_jx_at(*args), dtype=float).reshape(self.nm, self.nm) + 0.0
        )  # no -0.0 (see mech_linear)
        ji = np.asarray(self._mech_ji_at(*args), dtype=float).reshape(self.nm, -1)
        f = np.asarray(self._mech_rhs(*args), dtype=float)
        A = np.zeros((self.nm, self.n))
        A[:, ns:] = jx
        for col, c in enumerate(self.couplings):
            A[:, c.state_index] += ji[:, col]
        return A, f - jx @ xm - ji @ i

    def mech_power_quadratics_at(self, u: np.ndarray, direction: float, xm0: np.ndarray):
        """Second-order Taylor forms ``(H, g, c)`` of the mechanical powers about ``xm0``."""
        args = (xm0.tolist(), u.tolist(), direction)  # floats: see mech_linearized
        p0 = np.asarray(self._mech_power(*args), dtype=float)
        taylor = self._mech_power_taylor(*args)
        nm, k = self.nm, len(p0)
        gr = np.array([t[0] for t in taylor], dtype=float).reshape(k, nm)
        H = np.array([t[1] for t in taylor], dtype=float).reshape(k, nm, nm) / 2
        # p ≈ c0 + gr·(x − x0) + (x − x0)ᵀ H (x − x0)
        Hx = H @ xm0
        g = gr - 2 * Hx
        c = p0 - gr @ xm0 + Hx @ xm0
        return [(H[j], g[j], float(c[j])) for j in range(k)]

    def motor_currents(self, X: np.ndarray) -> np.ndarray:
        """Armature current of every coupled motor [A]."""
        return np.array([X[c.state_index] for c in self.couplings])


def _floats(a):
    """A 1-D array as a list of Python floats (the generated code's scalar arithmetic is
    several times faster on floats than on NumPy scalars); anything else as it is."""
    return a.tolist() if isinstance(a, np.ndarray) and a.ndim == 1 else a


def compile_system(system: System) -> CompiledSystem:
    """Compile a system (once per system object, see `System.derived`)."""
    return system.derived("_compiled", CompiledSystem)
