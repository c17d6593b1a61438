/*
 * shaft.h -- the shaft's stick/slip rule of the native core (cosim/native); its Python
 * home is cosim.engines.switched. Included by the in-process kernel and the FMU's
 * netlist models (netlist_model.h, shaft_transition).
 *
 * The shaft's direction is +1 or -1 while it moves, 0 while Coulomb friction holds it.
 * A moving shaft whose speed guard fires stops (the caller sets the speed to exactly
 * zero); a held one breaks away on the side whose guard fires (the net torque, with
 * friction opposing motion that way, beyond A_HYST): side 0 forwards, side 1 backwards.
 */
#ifndef COSIM_SHAFT_H
#define COSIM_SHAFT_H

/* The direction after the shaft guard of `side` fired at `direction`. */
static inline int shaft_after_event(int direction, int side)
{
    if (direction != 0) {
        return 0;
    }
    return side == 0 ? 1 : -1;
}

#endif /* COSIM_SHAFT_H */
