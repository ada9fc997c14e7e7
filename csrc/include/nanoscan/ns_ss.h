/* nanoscan: dense discrete state-space block (controllers of any order, SISO or MIMO).
 *
 * Difference equation, evaluated in this order at each call of ns_ss_step:
 *     y[k]   = C x[k] + D u[k]
 *     x[k+1] = A x[k] + B u[k]
 * A (nx x nx), B (nx x nu), C (ny x nx), D (ny x nu) are row-major arrays owned by the
 * caller and read only; x (nx) and a scratch vector (nx) are caller-owned and written.
 * nx = 0 is a static gain (A, B, C, x, work may then be NULL).
 * ns_ss_init_hessenberg declares A upper Hessenberg (A[i][j] = 0 for j < i - 1, as
 * scipy.linalg.hessenberg returns it after an orthogonal similarity): the step then skips
 * those zeros, about half the work of a dense A for the same input-output behaviour.
 */
#ifndef NANOSCAN_NS_SS_H
#define NANOSCAN_NS_SS_H

#include <stddef.h>
#include "nanoscan/ns_common.h"

#ifdef __cplusplus
extern "C" {
#endif

#define NS_SS_MAX_IO 8   /* inputs and outputs per block */

typedef struct {
    int nx, nu, ny;
    int hess;      /* 1: A is upper Hessenberg */
    const double *A, *B, *C, *D;
    double *x;     /* state, nx */
    double *work;  /* scratch, nx */
} ns_ss;

/* Bind the coefficient arrays and buffers; zeroes the state.
 * NS_ERR_ARG if a size is out of range (nx < 0, nu or ny not in 1..NS_SS_MAX_IO) or a
 * needed pointer is NULL. */
ns_status ns_ss_init(ns_ss *ss, int nx, int nu, int ny, const double *A, const double *B,
                     const double *C, const double *D, double *x, double *work);

/* As ns_ss_init, with A upper Hessenberg (entries below the first subdiagonal are not read). */
ns_status ns_ss_init_hessenberg(ns_ss *ss, int nx, int nu, int ny, const double *A, const double *B,
                                const double *C, const double *D, double *x, double *work);

/* Zero the state. */
ns_status ns_ss_reset(ns_ss *ss);

/* One step: y = C x + D u, then x <- A x + B u. No argument checks (hot path). */
void ns_ss_step(ns_ss *ss, const double *u, double *y);

#ifdef __cplusplus
}
#endif
#endif
