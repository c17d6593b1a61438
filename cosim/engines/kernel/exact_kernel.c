/* Compiled inner loop of the switched engine's exact (modal) propagator.
 *
 * Same algorithm as cosim/engines/propagator.py and cosim/engines/switched.py `_run_exact`, in C so
 * that a PWM period costs microseconds: PWM pieces, diode/clamp consistency, event
 * location on sums of exponentials, closed-form state, cycle integrals and energies.
 * Python owns every table: when the loop meets a configuration it has no data for it
 * returns a request (NEED_CHECK / NEED_MODAL), Python computes the entry (tableau,
 * eigen-decomposition) and calls run() again, which resumes where it stopped.
 * The structures Ctx, Modal and Check (and HASH_SIZE, MAX_CUTS) are generated from one
 * description, cosim/engines/kernel/layout.py, and prepended to this file when it is compiled
 * (cosim/engines/kernel/__init__.py); ctypes reads the same description.
 */
#include <complex.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#ifndef COSIM_KERNEL_LAYOUT_H
#error "compile through cosim.engines.kernel.load (it prepends the structure layouts)"
#endif
#include "linalg.h"     /* cosim/native: the eigen-decomposition, shared with the FMU */
#include "diode_rule.h" /* cosim/native: the diode-consistency rule, shared with the FMU */
#include "modal.h"      /* cosim/native: cexpm1, guards, root refinement, shared with the FMU */
#include "segment.h"    /* cosim/native: modal tables and the closed-form advance */
#include "event.h"      /* cosim/native: the event search */
#include "pwm.h"        /* cosim/native: the PWM gate rule */
#include "shaft.h"      /* cosim/native: the stick/slip rule */

#define MAX_M 16
#define MAX_G 40
#define MAX_F 64
#define MAX_PSI 16 /* terms of the increment integrals' double series */

enum { DONE = 0, NEED_CHECK = 1, NEED_MODAL = 2, BUFFER_FULL = 3, CHATTER = 4,
       INCONSISTENT = 5, TOO_BIG = 6, RELINEARIZE = 7, DIVERGED = 8 };


enum { OUT_GRID = 1, OUT_TIMES = 2, OUT_ENDS = 4 };

static int drifted(const Ctx *c) {
    for (int q = 0; q < c->n_drift; q++) {
        int k = c->drift_index[q];
        if (fabs(c->X[k] - c->about[k]) > c->drift_tol * c->drift_scale[k]) return 1;
    }
    return 0;
}

static uint64_t check_key(int g, int d) { return (uint64_t)g | ((uint64_t)d << 20); }
static uint64_t modal_key(int g, int d, int dir) {
    return (uint64_t)g | ((uint64_t)d << 20) | ((uint64_t)(dir + 1) << 52);
}
static long slot(uint64_t key) { return (long)((key * 0x9E3779B97F4A7C15ULL) >> 52); }

static const void *lookup(const uint64_t *keys, const void *const *vals, uint64_t key) {
    long s = slot(key) % HASH_SIZE;
    for (int p = 0; p < HASH_SIZE; p++, s = (s + 1) % HASH_SIZE) {
        if (keys[s] == 0) return NULL;
        if (keys[s] == key + 1) return vals[s];
    }
    return NULL;
}

static int insert(uint64_t *keys, const void **vals, uint64_t key, const void *v) {
    long s = slot(key) % HASH_SIZE;
    for (int p = 0; p < HASH_SIZE; p++, s = (s + 1) % HASH_SIZE) {
        if (keys[s] == 0 || keys[s] == key + 1) {
            keys[s] = key + 1;
            vals[s] = v;
            return 0;
        }
    }
    return -1;
}

int add_check(Ctx *c, int g, int d, const Check *e) {
    return insert(c->check_keys, (const void **)c->checks, check_key(g, d), e);
}
int add_modal(Ctx *c, int g, int d, int dir, const Modal *e) {
    return insert(c->modal_keys, (const void **)c->modals, modal_key(g, d, dir), e);
}
void clear_modals(Ctx *c) { memset(c->modal_keys, 0, sizeof(c->modal_keys)); }

/* Doubles that build_modal needs in its buffer for these sizes (complex parts first,
   then the real ones, then the ints). */
long modal_size(int m, int ng, int nq, int nz) {
    long cplx = 2L * m + 3L * m * m + (long)ng * m + (long)nq * m * m;
    long real = 2L * m + (long)nz * m + ng + (long)m * m + (long)ng * m + (long)nq * m * m;
    return 2 * cplx + real + (m + 2) / 2 + 1;
}

/* The modal form of dY/dt = M Y (m x m, row major, last row zero) for a system with no
   integrator states, as cosim/engines/propagator.py `modal_segments` builds it: guards
   (ng x m) and the tableau rows zr (nz x m) on Y, the power forms quads + more (each
   nq x m x m; more may be NULL: the rows that the mechanics add to a configuration's).
   Everything goes into buf (modal_size doubles) and md points into it. Returns 0, or 1
   when the eigenvectors are unusable: (|V|_F |V^-1|_F)^2 above max_cond2 (the caller
   splits or falls back, as the NumPy path does). */
int build_modal(int m, const double *M, int ng, const double *guards, int nq,
                const double *quads, const double *more, int nz, const double *zr,
                double max_cond2, double *buf, Modal *md) {
    if (m > MAX_M || ng > MAX_G) return 1;
    double complex *lam = (double complex *)buf, *V = lam + m, *Vinv = V + m * m;
    double complex *inv_lam = Vinv + m * m, *inv_pair = inv_lam + m, *gV = inv_pair + m * m;
    double complex *T = gV + ng * m;
    double *m_integ = (double *)(T + (long)nq * m * m), *zr_out = m_integ + m;
    double *g_held = zr_out + nz * m, *lam_zero = g_held + ng, *pair_zero = lam_zero + m;
    double *gY = pair_zero + m * m, *Q2 = gY + ng * m;
    int *ints = (int *)(Q2 + (long)nq * m * m);
    double complex work[4 * MAX_M * MAX_M + 4 * MAX_M];
    int iwork[MAX_M];
    if (!isfinite(la_eig(m, M, lam, V, Vinv, work, iwork))) return 1;
    double fv = 0.0, fi = 0.0;
    for (int i = 0; i < m * m; i++) {
        fv += creal(V[i] * conj(V[i]));
        fi += creal(Vinv[i] * conj(Vinv[i]));
    }
    if (!(fv * fi <= max_cond2)) return 1; /* also refuses NaN */
    for (int i = 0; i < m; i++) {
        if (!isfinite(creal(lam[i])) || !isfinite(cimag(lam[i]))) return 1;
        m_integ[i] = 0.0;
    }
    for (int j = 0; j < ng; j++) g_held[j] = 0.0;
    memcpy(gY, guards, sizeof(double) * ng * m);
    memcpy(zr_out, zr, sizeof(double) * nz * m);
    double complex QV[MAX_M * MAX_M];
    pa_modal_tables(m, lam, V, ng, guards, nq, quads, more, inv_lam, inv_pair, lam_zero,
                    pair_zero, gV, T, Q2, QV);
    for (int k = 0; k < m - 1; k++) ints[k] = k;
    ints[m - 1] = ints[m] = 0;
    *md = (Modal){.m = m, .nr = m - 1, .ni = 0, .nh = 0, .ng = ng, .has_held = 0,
                  .r = ints, .integ = ints + m - 1, .held = ints + m, .lam = lam, .V = V,
                  .Vinv = Vinv, .gV = gV, .T = T, .inv_lam = inv_lam, .inv_pair = inv_pair,
                  .m_integ = m_integ, .zr = zr_out, .g_held = g_held, .lam_zero = lam_zero,
                  .pair_zero = pair_zero, .gY = gY, .Q2 = Q2, .used = 0};
    return 0;
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static void start_period(Ctx *c) {
    double ps = c->t0 + c->k_period * c->T;
    double pe = c->t0 + (c->k_period + 1) * c->T;
    if (pe > c->t1 - 1e-9 * c->T) pe = c->t1;
    double tmp[MAX_CUTS];
    int k = 0, ngate = 0;
    for (int b = 0; b < c->ngb; b++)
        if (c->gate_of_branch[b] + 1 > ngate) ngate = c->gate_of_branch[b] + 1;
    tmp[k++] = ps;
    tmp[k++] = ps + c->T;
    /* Edges of both directions: the bridge swaps roles, the edge set is the union. */
    for (int g = 0; g < ngate && k + 4 <= MAX_CUTS; g++) {
        tmp[k++] = ps + c->on_p[g];
        tmp[k++] = ps + c->off_p[g];
        tmp[k++] = ps + c->on_m[g];
        tmp[k++] = ps + c->off_m[g];
    }
    qsort(tmp, k, sizeof(double), cmp_double);
    int nc = 0;
    for (int i = 0; i < k; i++) {
        if (tmp[i] >= pe) break;
        if (nc == 0 || tmp[i] != c->cuts[nc - 1]) c->cuts[nc++] = tmp[i];
    }
    c->cuts[nc++] = pe;
    c->ncuts = nc;
    c->icut = 0;
    c->t = ps;
    memcpy(c->E_start, c->E, sizeof(double) * c->ne);
    memset(c->iX_sum, 0, sizeof(double) * c->n);
    memset(c->iz_sum, 0, sizeof(double) * c->nz);
    c->in_period = 1;
}

static double next_sample(const Ctx *c) {
    if (c->out_mode & OUT_TIMES) return c->out_j < c->out_n ? c->out_t[c->out_j] : INFINITY;
    if (c->out_mode & OUT_GRID) return c->out_t0 + (double)c->out_j * c->out_dt;
    return INFINITY;
}

/* Output rows strictly inside [t, t_new) of the segment starting at c->t with modal
   coordinates w: the state at each instant in closed form (increment form, as the
   guards), written before the segment's end state replaces c->X. */
static void emit_samples(Ctx *c, const Modal *md, const double complex *w, const double *y,
                         double t_new, int cfg) {
    int m = md->m, n = c->n;
    double ts = next_sample(c);
    if (!(ts < t_new)) return;
    double complex vw[MAX_M * MAX_M], e[MAX_M], q[MAX_M], step[MAX_M];
    for (int k = 0; k < m; k++)
        for (int i = 0; i < m; i++) vw[k * m + i] = md->V[k * m + i] * w[i];
    /* On the regular grid, e^{lam s} - 1 from the previous sample's by one factor
       e^{lam dt}: (1 + e)(1 + step) - 1 (no cancellation, a rounding per sample), instead
       of a complex exponential per mode and sample. */
    int grid = !(c->out_mode & OUT_TIMES), have_e = 0;
    if (grid)
        for (int i = 0; i < m; i++) step[i] = pa_cexpm1(md->lam[i] * c->out_dt);
    for (; ts < t_new; c->out_j++, ts = next_sample(c)) {
        if (!(ts > c->last_row_t)) { have_e = 0; continue; } /* a row exists already */
        double s = ts - c->t;
        for (int i = 0; i < m; i++) {
            e[i] = have_e ? e[i] + step[i] + e[i] * step[i] : pa_cexpm1(md->lam[i] * s);
            if (md->ni) q[i] = pa_phi1_minus_h(md->lam[i], md->inv_lam[i], s, e[i]);
        }
        have_e = grid;
        long r = c->rows_n++;
        double *row = c->rows_X + r * n;
        memcpy(row, c->X, sizeof(double) * n); /* held states keep their value */
        for (int k = 0; k < md->nr; k++) {
            double a = y[k];
            for (int i = 0; i < m; i++) a += pa_re_mul(vw[k * m + i], e[i]);
            row[md->r[k]] = a;
        }
        if (md->ni) {
            double iY[MAX_M];
            for (int k = 0; k < m; k++) {
                double b = y[k] * s;
                for (int i = 0; i < m; i++) b += pa_re_mul(vw[k * m + i], q[i]);
                iY[k] = b;
            }
            for (int q = 0; q < md->ni; q++) {
                double a = 0;
                for (int k = 0; k < m; k++) a += md->m_integ[q * m + k] * iY[k];
                row[md->integ[q]] = c->X[md->integ[q]] + a;
            }
        }
        c->rows_t[r] = ts;
        c->rows_cfg[r] = cfg;
        c->last_row_t = ts;
    }
}

/* Output rows the segment [c->t, t_end) may write (an upper bound). */
static long samples_within(const Ctx *c, double t_end) {
    long k = 1; /* its end */
    if (c->out_mode & OUT_TIMES) {
        for (long j = c->out_j; j < c->out_n && c->out_t[j] < t_end; j++) k++;
    } else if (c->out_mode & OUT_GRID) {
        k += (long)((t_end - c->t) / c->out_dt) + 2;
    }
    return k;
}

/* The first guard to fire within [0, h] (its index, or -1) and when (*s_hit), by the
   native rule (event.h). cv: guard coefficients on the modes, g0: their values at s = 0;
   only the guards that can reach zero within h are searched. */
static int first_hit(const Ctx *c, const Modal *md, const double complex *cv, const double *g0,
                     double h, double *s_hit) {
    int m = md->m, open[MAX_G], nopen = 0;
    double B[MAX_M], og0[MAX_G];
    double complex ocv[MAX_G * MAX_M];
    pa_mode_reach(m, md->lam, h, B);
    for (int j = 0; j < md->ng; j++) {
        if (!pa_may_fire(m, cv + j * m, g0[j], B)) continue;
        memcpy(ocv + nopen * m, cv + j * m, sizeof(double complex) * m);
        og0[nopen] = g0[j];
        open[nopen++] = j;
    }
    *s_hit = h;
    if (nopen == 0) return -1;
    int k = pa_first_event(m, md->lam, c->nf, c->fractions, h, nopen, ocv, og0, s_hit);
    return k < 0 ? -1 : open[k];
}

/* One segment ending at t_end or at an event before it: returns the event guard index
   or -1; the output samples inside it are written as rows of configuration cfg. */
static int segment(Ctx *c, const Modal *md, double t_end, double *h_used, int cfg) {
    double h = t_end - c->t;
    int m = md->m, ng = md->ng;
    double complex w[MAX_M], cv[MAX_G * MAX_M];
    double y[MAX_M], g0[MAX_G];
    for (int i = 0; i < md->nr; i++) y[i] = c->X[md->r[i]];
    y[m - 1] = 1.0;
    for (int i = 0; i < m; i++) {
        double complex a = 0;
        for (int k = 0; k < m; k++) a += md->Vinv[i * m + k] * y[k];
        w[i] = a;
    }
    /* guard coefficients on the modes, with held states folded in */
    for (int j = 0; j < ng; j++) {
        double shift = 0.0;
        if (md->has_held)
            for (int q = 0; q < md->nh; q++) shift += md->g_held[j * md->nh + q] * c->X[md->held[q]];
        for (int i = 0; i < m; i++)
            cv[j * m + i] = (md->gV[j * m + i] + shift * md->V[(m - 1) * m + i]) * w[i];
        double a = shift;
        for (int k = 0; k < m; k++) a += md->gY[j * m + k] * y[k];
        g0[j] = a;
    }
    double s_hit;
    int hit = first_hit(c, md, cv, g0, h, &s_hit);
    if (hit >= 0) h = s_hit;
    *h_used = h;
    emit_samples(c, md, w, y, hit < 0 ? t_end : c->t + h, cfg);
    /* closed-form advance (segment.h) */
    PaForms forms = {.m = m, .lam = md->lam, .V = md->V, .inv_lam = md->inv_lam,
                     .inv_pair = md->inv_pair, .pair_zero = md->pair_zero, .ne = c->ne,
                     .T = md->T, .Q2 = md->Q2};
    PaPsi psi = {.series = c->psi_series, .order = c->psi_order, .limit = c->series_limit};
    double iY[MAX_M], iiY[MAX_M], Xr[MAX_M];
    pa_advance(&forms, &psi, w, y, h, Xr, iY, md->ni ? iiY : NULL, c->E);
    double Xold_int[MAX_M];
    for (int q = 0; q < md->ni; q++) Xold_int[q] = c->X[md->integ[q]];
    for (int i = 0; i < md->nr; i++) {
        c->X[md->r[i]] = Xr[i];
        c->iX_sum[md->r[i]] += iY[i];
    }
    for (int q = 0; q < md->ni; q++) {
        double a = 0, b = 0;
        for (int k = 0; k < m; k++) {
            a += md->m_integ[q * m + k] * iY[k];
            b += md->m_integ[q * m + k] * iiY[k];
        }
        c->X[md->integ[q]] = Xold_int[q] + a;
        c->iX_sum[md->integ[q]] += Xold_int[q] * h + b;
    }
    for (int z = 0; z < c->nz; z++) {
        double a = 0;
        for (int k = 0; k < m; k++) a += md->zr[z * m + k] * iY[k];
        c->iz_sum[z] += a;
    }
    return hit;
}

static void record_row(Ctx *c, int cfg_index) {
    if (!(c->t > c->last_row_t)) return;
    long r = c->rows_n++;
    c->rows_t[r] = c->t;
    memcpy(c->rows_X + r * c->n, c->X, sizeof(double) * c->n);
    c->rows_cfg[r] = cfg_index;
    c->last_row_t = c->t;
}

/* Gate bits at offset tm [s] into the period (the bridge's roles by c->gate_dir). */
static int gates_at(const Ctx *c, double tm) {
    const double *on = c->gate_dir >= 0 ? c->on_p : c->on_m;
    const double *off = c->gate_dir >= 0 ? c->off_p : c->off_m;
    int gbits = 0;
    for (int b = 0; b < c->ngb; b++) {
        int g = c->gate_of_branch[b];
        if (pwm_gate_at(tm, on[g], off[g])) gbits |= 1 << b;
    }
    return gbits;
}

/* Diode / clamp states consistent with X under gbits (c->dbits updated, *ce its check):
   DONE, or NEED_CHECK (a pattern without its check) or INCONSISTENT. */
static int consistent(Ctx *c, int gbits, const Check **ce_out) {
    for (;;) {
        const Check *ce = lookup(c->check_keys, (const void *const *)c->checks,
                                 check_key(gbits, c->dbits));
        if (!ce) {
            c->req_gbits = gbits;
            c->req_dbits = c->dbits;
            return NEED_CHECK;
        }
        int nd = c->nd, worst = -1;
        double wv = 0.0;
        for (int j = 0; j < nd; j++) {
            int row = ce->d_on[j] ? j : nd + j;
            double v = ce->c0[row];
            for (int k = 0; k < c->n; k++) v += ce->C[row * c->n + k] * c->X[k];
            double viol = diode_violation(ce->d_on[j], v, v, c->i_unit);
            if (viol > wv) { wv = viol; worst = j; }
        }
        if (worst < 0) {
            c->flips = 0;
            *ce_out = ce;
            return DONE;
        }
        if (diode_search_gives_up(c->diode_seen, &c->flips, (uint64_t)c->dbits,
                                  diode_flip_limit(nd))) return INCONSISTENT;
        c->dbits ^= 1 << worst;
    }
}

int run(Ctx *c) {
    if (c->n + 1 > MAX_M || c->nd > 30 || c->ngb > 20 || c->psi_order > MAX_PSI) return TOO_BIG;
    for (;;) {
        if (!c->in_period) {
            if (c->t0 + c->k_period * c->T >= c->t1 - 1e-9 * c->T) return DONE;
            if (c->cyc_n >= c->cyc_cap) return BUFFER_FULL;
            start_period(c);
        }
        while (c->icut < c->ncuts - 1) {
            double ta = c->cuts[c->icut], tb = c->cuts[c->icut + 1];
            if (tb <= ta) { c->icut++; continue; }
            if (c->t < ta) c->t = ta;
            while (c->t < tb) {
                if (c->ev_n >= c->ev_cap) return BUFFER_FULL;
                int gbits = gates_at(c, 0.5 * (c->t + tb) - (c->t0 + c->k_period * c->T));
                const Check *ce = NULL;
                int rc = consistent(c, gbits, &ce);
                if (rc != DONE) return rc;
                const Modal *md = lookup(c->modal_keys, (const void *const *)c->modals,
                                         modal_key(gbits, c->dbits, c->direction));
                if (!md) {
                    c->req_gbits = gbits;
                    c->req_dbits = c->dbits;
                    c->req_dir = c->direction;
                    return NEED_MODAL;
                }
                ((Modal *)md)->used = 1;
                double h_used, t_end = tb;
                if (c->n_drift > 0 && c->t_check > c->t && c->t_check < tb) t_end = c->t_check;
                long need = samples_within(c, t_end);
                if (c->rows_n + need > c->rows_cap) {
                    c->rows_need = c->rows_n + need;
                    return BUFFER_FULL;
                }
                int hit = segment(c, md, t_end, &h_used, ce->index);
                c->last_cfg = ce->index;
                c->segments++;
                for (int k = 0; k < c->n; k++)
                    if (!isfinite(c->X[k])) return DIVERGED; /* never hand back NaN */
                double t_new = hit < 0 ? t_end : c->t + h_used;
                int relin_now = 0;
                if (hit >= 0) {
                    /* nonlinear mechanics: both shaft modes must share one linearisation */
                    relin_now = hit >= c->nd && c->n_drift > 0;
                    int code;
                    if (hit < c->nd) {
                        code = 2 * hit + ((c->dbits >> hit) & 1); /* odd: it was on */
                        c->dbits ^= 1 << hit;
                    } else { /* stick / slip (shaft.h) */
                        int next = shaft_after_event(c->direction, hit - c->nd);
                        code = c->direction == 0 ? -2 - (hit - c->nd) : -1; /* -2 fwd, -3 back */
                        if (next == 0) c->X[c->sidx] = 0.0;
                        else c->gate_dir = next;
                        c->direction = next;
                    }
                    c->ev_t[c->ev_n] = t_new;
                    c->ev_code[c->ev_n++] = code;
                    if (t_new - c->pile_t < c->pile_window) {
                        if (++c->pile_n > c->pile_limit) { c->t = t_new; return CHATTER; }
                    } else {
                        c->pile_n = 0;
                    }
                    c->pile_t = t_new;
                }
                c->t = t_new;
                if (c->out_mode & OUT_ENDS) record_row(c, ce->index);
                if (relin_now) return RELINEARIZE;
                if (c->n_drift > 0) {
                    /* a stale linearisation is replaced at once, not at the period's end */
                    if (c->t - c->t_lin >= c->h_min && drifted(c)) return RELINEARIZE;
                    if (c->t >= c->t_check) c->t_check = c->t + c->h_check;
                }
            }
            c->icut++;
        }
        /* end of period: cycle averages */
        double ps = c->t0 + c->k_period * c->T;
        double dt = c->cuts[c->ncuts - 1] - ps;
        long q = c->cyc_n++;
        c->cyc_t[q] = ps;
        for (int k = 0; k < c->n; k++) c->cyc_X[q * c->n + k] = c->iX_sum[k] / dt;
        for (int k = 0; k < c->nz; k++) c->cyc_z[q * c->nz + k] = c->iz_sum[k] / dt;
        for (int k = 0; k < c->ne; k++) c->cyc_E[q * c->ne + k] = (c->E[k] - c->E_start[k]) / dt;
        c->in_period = 0;
        c->k_period++;
    }
}
