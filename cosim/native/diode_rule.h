/* The diode-consistency rule (native core, cosim/native), shared by the in-process kernel and
 * the exported FMUs (netlist_switched.h, netlist_averaged.h); the Python engines take it
 * from cosim.engines.events.diode_violation, and the unit from DIODE_CURRENT_UNIT there.
 *
 * A conducting diode or clamp is violated by reverse current, counted in units of
 * `current_unit` [A] (1 mA weighs as 1 V); a blocking one by the voltage above its
 * threshold [V]. Positive: inconsistent; the most violated one flips first. */
#ifndef COSIM_DIODE_RULE_H
#define COSIM_DIODE_RULE_H

static inline double diode_violation(int on, double forward_current, double overvoltage,
                                     double current_unit)
{
    return on ? -forward_current / current_unit : overvoltage;
}

#endif
