"""Event rules shared by every engine and the FMU export: commutation and stick/slip hysteresis.

One home for the margins that keep a located event from firing again at once on
rounding error. The switched engine, the averaged engine and the generated FMU C read
them from here.
"""

from __future__ import annotations

__all__ = ["I_HYST", "V_HYST", "A_HYST", "W_HYST", "PILE_WINDOW", "PILE_LIMIT"]

#: Hysteresis of diode commutation: current [A] and voltage [V] margins.
I_HYST = 1e-9
V_HYST = 1e-9
#: Hysteresis of the shaft's stick / slip logic: acceleration [rad/s²] and speed [rad/s]
#: margins, so that a shaft that just broke away does not stick again on rounding error.
A_HYST = 1e-6
W_HYST = 1e-12
#: Events closer together than this fraction of a PWM period count as piling up.
PILE_WINDOW = 1e-9
PILE_LIMIT = 60
