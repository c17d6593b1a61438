"""ngspice export of a `System`: the netlist from the one definition, a batch run, results.

`cosim.spice.netlist` writes the netlist (the mapping of every primitive is in its
docstring); `cosim.spice.ngspice` runs ngspice and reads back the waveforms, their cycle
averages and an energy ledger.
"""

from cosim.spice.netlist import DIODE_IS, DIODE_N, NGSPICE_MISSING, to_netlist
from cosim.spice.ngspice import SpiceResult, run_ngspice, simulate_spice

__all__ = [
    "to_netlist",
    "run_ngspice",
    "simulate_spice",
    "SpiceResult",
    "NGSPICE_MISSING",
    "DIODE_IS",
    "DIODE_N",
]
