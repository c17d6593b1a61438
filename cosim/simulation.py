"""The front door: `simulate(system, u=..., t_span=..., fidelity=...)`.

The fidelity list and the dispatch to the engines live in `cosim.engines.dispatch`
(engines call it there, never through this front door).
"""

from __future__ import annotations

from cosim.engines.dispatch import FIDELITIES, simulate

__all__ = ["simulate", "FIDELITIES"]
