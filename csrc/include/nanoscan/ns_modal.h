/* nanoscan: SISO discrete state space in real modal (block-diagonal) form, for controllers.
 *
 * n1 real poles (1x1 blocks) then n2 complex pairs (2x2 blocks), coefficients in one array:
 *     1x1 block i:  phi_i, b_i, c_i                                   (3 doubles)
 *     2x2 block j:  p00, p01, p10, p11, b0, b1, c0, c1                (8 doubles, row-major P)
 * Difference equation of one call of ns_modal_step (input e, output y):
 *     y[k]   = (sum_i c_i x_i[k] + sum_j (c0 x_j0[k] + c1 x_j1[k])) + d e[k]   (in this order;
 *              sum_i as (sum over even i + sum over odd i) + the last i when n1 is odd)
 *     x_i[k+1] = phi_i x_i[k] + b_i e[k]
 *     [x_j0; x_j1][k+1] = P_j [x_j0; x_j1][k] + [b0; b1] e[k]
 * The cost is 3 n1 + 8 n2 multiply-adds per step instead of nx^2 for a dense A.
 * nanoscan.sim builds this form from a controller's eigen-decomposition when it is well
 * conditioned (else it keeps a Hessenberg ns_ss). Caller-owned coefficients and state.
 */
#ifndef NANOSCAN_NS_MODAL_H
#define NANOSCAN_NS_MODAL_H

#include "nanoscan/ns_common.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    int n1, n2;
    const double *coef;   /* 3 n1 + 8 n2 */
    double d;
    double *x;            /* state, n1 + 2 n2 */
} ns_modal;

/* Bind coefficients and state (zeroed). NS_ERR_ARG on negative sizes or NULL pointers. */
ns_status ns_modal_init(ns_modal *m, int n1, int n2, const double *coef, double d, double *x);

/* Zero the state. */
ns_status ns_modal_reset(ns_modal *m);

/* One step: returns y, advances x. No checks (hot path). */
double ns_modal_step(ns_modal *m, double e);

#ifdef __cplusplus
}
#endif
#endif
