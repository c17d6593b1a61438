"""Energy-ledger booking of circuit branches by role: the one rule every ledger reads.

A branch's energy over a run goes to one account of the ledger, chosen by its role and
kind (`account`): a ``"source"`` branch is an *input*; a resistive ``"load"`` or
``"storage"`` branch is energy *delivered* to the load or the store; an inductor or
capacitor holds *stored* energy (booked from the states); a resistive ``"emf"`` branch
is *converted* to mechanical energy (booked on the shaft side); every other resistive
branch *dissipates*. The engines' results, the ngspice ledger, the FMU export and the
PWM study all book with these functions, so a new role is added here once.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

__all__ = [
    "DELIVERED_ROLES",
    "LOSS_KINDS",
    "Account",
    "account",
    "branches_in",
    "delivered_branches",
    "kind_of_role",
    "loss_kind",
]

Account = Literal["input", "delivered", "stored", "converted", "dissipated"]

#: Roles whose resistive branches take the energy the damper delivers (load or store).
DELIVERED_ROLES: tuple[str, ...] = ("load", "storage")

#: Dissipation kinds reported by the studies, with the branch roles each one sums.
LOSS_KINDS: dict[str, tuple[str, ...]] = {
    "winding": ("winding",),
    "channel": ("channel", "limiter"),  # a MOSFET's conduction limit is its channel's
    "diode": ("body_diode", "diode"),
    "avalanche": ("avalanche",),
}


def account(branch) -> Account:
    """The ledger account of one branch (a `cosim.circuit` branch: ``role``, ``kind``)."""
    if branch.role == "source":
        return "input"
    if branch.kind != "resistive":
        return "stored"
    if branch.role in DELIVERED_ROLES:
        return "delivered"
    if branch.role == "emf":
        return "converted"
    return "dissipated"


def branches_in(branches: Sequence, which: Account) -> list[int]:
    """Indices of the ``branches`` booked to account ``which``."""
    return [k for k, b in enumerate(branches) if account(b) == which]


def delivered_branches(branches: Sequence, storage: str) -> list[int]:
    """Indices of the branches of element ``storage`` that take the delivered power.

    Their power summed is the regenerated power ``p_rege`` [W].
    """
    return [k for k, b in enumerate(branches) if b.element == storage and b.role in DELIVERED_ROLES]


def kind_of_role(role: str) -> str | None:
    """The `LOSS_KINDS` kind a dissipating role is reported under, or None if unlisted."""
    return next((kind for kind, roles in LOSS_KINDS.items() if role in roles), None)


def loss_kind(branch) -> str | None:
    """The `LOSS_KINDS` kind a dissipating branch is reported under, or None."""
    if account(branch) != "dissipated":
        return None
    return kind_of_role(branch.role)
