/*
 * circuit_core.h -- run-time assembly of a switched netlist, included by the model files
 * that cosim.fmu.export generates from a cosim System (never by the runtime itself).
 *
 * A cosim circuit has too many conduction configurations to enumerate (2^18 for the
 * paper's bridge), so the generated model carries the netlist as tables and this code
 * assembles, for the configuration met, the sparse tableau of cosim.circuit:
 *
 *     KCL at every free node:            sum_k inc[k][n] i_k = 0
 *     resistive branch k:                v_k - r_k i_k = e_k
 *     inductor branch k (state j):       i_k = x_j
 *     capacitor branch k (state j):      v_k = x_j
 *     shorted inductor k (L -> 0):       v_k = 0
 *
 * over z = (node voltages, branch currents), with v_k = V(pos) - V(neg). The inverse of
 * the tableau matrix is cached per configuration in the instance workspace (model.h),
 * valid for the parameter vector it was computed with; z = M^-1 b(x) then gives every
 * branch current and voltage.
 *
 * The including file defines before inclusion: CC_NP, CC_NV, CC_NB, CC_NSW, CC_CACHE,
 * the tables cc_branch_pos[], cc_branch_neg[] (node index, -1 for ground),
 * cc_branch_kind[] (0 resistive, 1 inductor, 2 capacitor, 3 inductor shorted: the averaged
 * fidelity's L -> 0 circuit), cc_branch_state[] (state index, -1), cc_branch_switch[] (switch index, -1) and the functions
 * cc_branch_resistance(p, r_off, r_on) and cc_branch_emf(p, u, X, t, e_off, e_on).
 */
#ifndef COSIM_CIRCUIT_CORE_H
#define COSIM_CIRCUIT_CORE_H

#include <math.h>
#include <string.h>

#include "linalg.h"

#define CC_NZ (CC_NV + CC_NB)

typedef struct {
    double p_copy[CC_NP];
    double lu[CC_NZ * CC_NZ];
    double minv[CC_CACHE][CC_NZ * CC_NZ];
    unsigned long key[CC_CACHE];
    int used[CC_CACHE];
    int pivot[CC_NZ];
    int valid;
    int next;
    unsigned long memo_key[CC_CACHE];
    unsigned long memo_value[CC_CACHE];
    int memo_used[CC_CACHE];
    int memo_next;
} CcWork;

/* Number of doubles of workspace (model_workspace_doubles). */
#define CC_WORK_DOUBLES ((int)((sizeof(CcWork) + sizeof(double) - 1) / sizeof(double)))

typedef struct {
    const double *minv;
    double b[CC_NZ];
    double z[CC_NZ];
    double v[CC_NB];
    double i[CC_NB];
} CcEval;

static CcWork *cc_work(const double *p)
{
    /* The workspace follows the parameters in the block the runtime allocated. */
    return (CcWork *)(void *)(p + CC_NP);
}

static int cc_branch_on(unsigned long key, int k)
{
    int s = cc_branch_switch[k];
    return s >= 0 ? (int)((key >> s) & 1UL) : 0;
}

/* Invert the tableau matrix of configuration `key`; returns 0 or 1 if singular. */
static int cc_invert(const double *p, unsigned long key, double *out)
{
    CcWork *w = cc_work(p);
    double r_off[CC_NB];
    double r_on[CC_NB];
    double *a = w->lu;
    int *piv = w->pivot;
    int i;
    int j;
    int k;

    cc_branch_resistance(p, r_off, r_on);
    memset(a, 0, sizeof(double) * CC_NZ * CC_NZ);
    for (k = 0; k < CC_NB; k++) {
        int row = CC_NV + k;
        int pos = cc_branch_pos[k];
        int neg = cc_branch_neg[k];
        if (pos >= 0) {
            a[pos * CC_NZ + CC_NV + k] += 1.0;
        }
        if (neg >= 0) {
            a[neg * CC_NZ + CC_NV + k] -= 1.0;
        }
        if (cc_branch_kind[k] == 1) {
            a[row * CC_NZ + CC_NV + k] = 1.0;
            continue;
        }
        if (pos >= 0) {
            a[row * CC_NZ + pos] += 1.0;
        }
        if (neg >= 0) {
            a[row * CC_NZ + neg] -= 1.0;
        }
        if (cc_branch_kind[k] == 0) {
            a[row * CC_NZ + CC_NV + k] = -(cc_branch_on(key, k) ? r_on[k] : r_off[k]);
        }
    }
    if (la_lu(CC_NZ, a, piv) != 0) {
        return 1;
    }
    /* Columns of the inverse: solve for each unit vector. */
    for (j = 0; j < CC_NZ; j++) {
        double col[CC_NZ];
        for (i = 0; i < CC_NZ; i++) {
            col[i] = i == j ? 1.0 : 0.0;
        }
        la_lu_solve(CC_NZ, a, piv, col);
        for (i = 0; i < CC_NZ; i++) {
            if (!isfinite(col[i])) {
                return 1;
            }
            out[i * CC_NZ + j] = col[i];
        }
    }
    return 0;
}

/* Cached inverse of configuration `key` (NULL if the configuration is singular). */
static const double *cc_configuration(const double *p, unsigned long key)
{
    CcWork *w = cc_work(p);
    int s;

    if (!w->valid || memcmp(w->p_copy, p, sizeof(double) * CC_NP) != 0) {
        memcpy(w->p_copy, p, sizeof(double) * CC_NP);
        memset(w->used, 0, sizeof w->used);
        memset(w->memo_used, 0, sizeof w->memo_used);
        w->next = 0;
        w->memo_next = 0;
        w->valid = 1;
    }
    for (s = 0; s < CC_CACHE; s++) {
        if (w->used[s] && w->key[s] == key) {
            return w->minv[s];
        }
    }
    s = w->next;
    w->next = (w->next + 1) % CC_CACHE;
    w->used[s] = 0;
    if (cc_invert(p, key, w->minv[s]) != 0) {
        return NULL;
    }
    w->key[s] = key;
    w->used[s] = 1;
    return w->minv[s];
}

/* Branch currents and voltages of configuration `key` at the full state X. */
static int cc_evaluate(const double *p, const double *u, const double *X, double t,
                       unsigned long key, CcEval *ev)
{
    double e_off[CC_NB];
    double e_on[CC_NB];
    int k;
    int r;

    ev->minv = cc_configuration(p, key);
    if (ev->minv == NULL) {
        return 4;
    }
    cc_branch_emf(p, u, X, t, e_off, e_on);
    for (r = 0; r < CC_NV; r++) {
        ev->b[r] = 0.0;
    }
    for (k = 0; k < CC_NB; k++) {
        double value;
        if (cc_branch_kind[k] == 0) {
            value = cc_branch_on(key, k) ? e_on[k] : e_off[k];
        } else {
            value = cc_branch_kind[k] == 3 ? 0.0 : X[cc_branch_state[k]];
        }
        ev->b[CC_NV + k] = value;
    }
    {
        /* z = M^-1 b over the nonzero entries of b only (KCL rows and most branches
         * have none): a few columns instead of all. */
        int nz[CC_NZ];
        int n_nz = 0;
        int c;
        for (c = CC_NV; c < CC_NZ; c++) {
            if (ev->b[c] != 0.0) {
                nz[n_nz++] = c;
            }
        }
        for (r = 0; r < CC_NZ; r++) {
            const double *row = ev->minv + r * CC_NZ;
            double sum = 0.0;
            for (c = 0; c < n_nz; c++) {
                sum += row[nz[c]] * ev->b[nz[c]];
            }
            ev->z[r] = sum;
        }
    }
    for (k = 0; k < CC_NB; k++) {
        double vp = cc_branch_pos[k] >= 0 ? ev->z[cc_branch_pos[k]] : 0.0;
        double vn = cc_branch_neg[k] >= 0 ? ev->z[cc_branch_neg[k]] : 0.0;
        ev->v[k] = vp - vn;
        ev->i[k] = ev->z[CC_NV + k];
    }
    return 0;
}

#ifdef CC_WITH_MEMO
/* Remembered diode pattern for a search key (a start hint only). */
static int cc_memo_get(const double *p, unsigned long key, unsigned long *value)
{
    CcWork *w = cc_work(p);
    int s;

    for (s = 0; s < CC_CACHE; s++) {
        if (w->memo_used[s] && w->memo_key[s] == key) {
            *value = w->memo_value[s];
            return 1;
        }
    }
    return 0;
}

static void cc_memo_put(const double *p, unsigned long key, unsigned long value)
{
    CcWork *w = cc_work(p);
    int s;

    for (s = 0; s < CC_CACHE; s++) {
        if (w->memo_used[s] && w->memo_key[s] == key) {
            w->memo_value[s] = value;
            return;
        }
    }
    s = w->memo_next;
    w->memo_next = (w->memo_next + 1) % CC_CACHE;
    w->memo_key[s] = key;
    w->memo_value[s] = value;
    w->memo_used[s] = 1;
}

#endif /* CC_WITH_MEMO */

#endif /* COSIM_CIRCUIT_CORE_H */
