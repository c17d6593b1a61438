"""The paper's hybrid four-switch H-bridge damper (paper Fig. scheme-bidirection).

Nodes: the damper motor between ``A`` (+) and ``B`` (−); ``S1: A–X``, ``S2: B–X``,
``S3: Y–A``, ``S4: Y–B``; the storage between ``X`` (+) and ``Y`` (−), ``Y`` the reference.
S1 and S2 are back-to-back N-channel pairs (they must block both polarities); S3 and S4
are P-channel MOSFETs whose body diodes form the low side of a rectifier bridge
(conducting from Y towards A or B only).
"""

from __future__ import annotations

from cosim.models.components import BidirectionalSwitch, DCMotor, Mosfet, MosfetRatings

from cosim.circuit import Element

__all__ = ["hybrid_bridge", "bridge_gate_logic", "IRF520", "IRF9520", "NEAR_IDEAL_SWITCH"]

#: IRF520 (N-channel): R_DS(on) <= 0.27 Ω, V_(BR)DSS 100 V, V_SD <= 1.6 V at 10 A.
#: The body diode is fitted as 0.7 V + 0.09 Ω (0.7 V at low current, 1.6 V at 10 A).
IRF520 = MosfetRatings(
    on_resistance=0.27,
    breakdown_voltage=100.0,
    body_diode_voltage=0.7,
    body_diode_resistance=0.09,
    avalanche_resistance=1.0,
    off_resistance=1e6,
    source="IRF520 datasheet (R_DS(on), V_(BR)DSS, V_SD); PWL fit and leakage: cosim choice",
)
#: IRF9520 (P-channel): R_DS(on) <= 0.60 Ω, V_(BR)DSS −100 V, V_SD <= 1.5 V at 6 A.
IRF9520 = MosfetRatings(
    on_resistance=0.60,
    breakdown_voltage=100.0,
    body_diode_voltage=0.7,
    body_diode_resistance=0.13,
    avalanche_resistance=1.0,
    off_resistance=1e6,
    source="IRF9520 datasheet (R_DS(on), V_(BR)DSS, V_SD); PWL fit and leakage: cosim choice",
)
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


def bridge_gate_logic(d_r: float, d_d: float, direction: int, scheme: str) -> dict[str, float]:
    """Gate duties of the bridge (paper §Bidirectional damping).

    Forward motion (A positive): S3 open, S4 closed, S1 takes D_r and S2 takes D_d.
    Reverse: S3 closed, S4 open, S1 and S2 exchange roles. Dynamic braking holds S3 and
    S4 open and S1 closed while S2 is modulated (the paper's special case ii).
    """
    if scheme == "dynamic":
        return {"S1": d_r, "S2": d_d, "S3": 0.0, "S4": 0.0}
    if direction >= 0:
        return {"S1": d_r, "S2": d_d, "S3": 0.0, "S4": 1.0}
    return {"S1": d_d, "S2": d_r, "S3": 1.0, "S4": 0.0}
