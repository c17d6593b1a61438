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

/* Most flips one search makes before it declares chattering: 4 nd + 8, capped at
 * MAX_DIODE_FLIPS (cosim.engines.events.diode_flip_limit, the Python rule). */
static inline int diode_flip_limit(int n_diodes)
{
    const int limit = 4 * n_diodes + 8;
    return limit < MAX_DIODE_FLIPS ? limit : MAX_DIODE_FLIPS;
}

/* The search flips the most violated diode until none is. It gives up (the circuit has
 * no consistent pattern at this state: chattering) after `limit` flips (at most
 * MAX_DIODE_FLIPS), or as soon as it meets a pattern again: the flips are a function of
 * the pattern at a fixed state, so a repeat is a cycle that the limit would end with the
 * same verdict. Call this with the pattern a flip is about to leave: 1 means give up;
 * else the pattern is recorded in seen[*n] (seen holds MAX_DIODE_FLIPS patterns; *n = 0
 * starts a search). */
static inline int diode_search_gives_up(uint64_t *seen, int *n, uint64_t pattern, int limit)
{
    int k;

    for (k = 0; k < *n; k++) {
        if (seen[k] == pattern) {
            return 1;
        }
    }
    if (*n >= limit || *n >= MAX_DIODE_FLIPS) {
        return 1;
    }
    seen[(*n)++] = pattern;
    return 0;
}

#endif
