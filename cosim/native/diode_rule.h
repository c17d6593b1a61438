/* The diode-consistency rule and the one termination rule of its search (native core,
 * cosim/native), shared by the in-process kernel and the exported FMUs
 * (netlist_switched.h, netlist_averaged.h); the Python engines take the rule from
 * cosim.engines.events.diode_violation, the unit DIODE_CURRENT_UNIT and the limit
 * MAX_DIODE_FLIPS from there too (the includer defines MAX_DIODE_FLIPS from it: the
 * kernel's generated layout, the FMU's generated model file).
 *
 * A conducting diode or clamp is violated by reverse current, counted in units of
 * `current_unit` [A] (1 mA weighs as 1 V); a blocking one by the voltage above its
 * threshold [V]. Positive: inconsistent; the most violated one flips first. */
#ifndef COSIM_DIODE_RULE_H
#define COSIM_DIODE_RULE_H

#include <stdint.h>

#ifndef MAX_DIODE_FLIPS
#error "MAX_DIODE_FLIPS: defined by the includer, from cosim.engines.events"
#endif

static inline double diode_violation(int on, double forward_current, double overvoltage,
                                     double current_unit)
{
    return on ? -forward_current / current_unit : overvoltage;
}

/* The search flips the most violated diode until none is. It gives up (the circuit has
 * no consistent pattern at this state: chattering) at the first pattern it meets again
 * (the flips are a function of the pattern at a fixed state, so a repeat is a cycle) or
 * when MAX_DIODE_FLIPS flips have not settled it. Call this with the pattern a flip is
 * about to leave: 1 means give up; else the pattern is recorded in seen[*n] (seen holds
 * MAX_DIODE_FLIPS patterns; *n = 0 starts a search). */
static inline int diode_search_gives_up(uint64_t *seen, int *n, uint64_t pattern)
{
    int k;

    for (k = 0; k < *n; k++) {
        if (seen[k] == pattern) {
            return 1;
        }
    }
    if (*n >= MAX_DIODE_FLIPS) {
        return 1;
    }
    seen[(*n)++] = pattern;
    return 0;
}

#endif
