#include "ns_simd.h"       /* first: compiler settings, SIMD builds */
#include <string.h>
#include "nanoscan/ns_ss.h"
#include "ns_ss_impl.h"

ns_status ns_ss_init(ns_ss *ss, int nx, int nu, int ny, const double *A, const double *B,
                     const double *C, const double *D, double *x, double *work) {
    if (!ss || nx < 0 || nu < 1 || nu > NS_SS_MAX_IO || ny < 1 || ny > NS_SS_MAX_IO || !D)
        return NS_ERR_ARG;
    if (nx > 0 && (!A || !B || !C || !x || !work)) return NS_ERR_ARG;
    ss->nx = nx; ss->nu = nu; ss->ny = ny;
    ss->A = A; ss->B = B; ss->C = C; ss->D = D;
    ss->x = x; ss->work = work;
    ss->hess = 0;
    return ns_ss_reset(ss);
}

ns_status ns_ss_init_hessenberg(ns_ss *ss, int nx, int nu, int ny, const double *A, const double *B,
                                const double *C, const double *D, double *x, double *work) {
    ns_status s = ns_ss_init(ss, nx, nu, ny, A, B, C, D, x, work);
    if (s == NS_OK) ss->hess = 1;
    return s;
}

ns_status ns_ss_reset(ns_ss *ss) {
    if (!ss) return NS_ERR_ARG;
    if (ss->nx > 0) memset(ss->x, 0, (size_t)ss->nx * sizeof(double));
    return NS_OK;
}

void ns_ss_step(ns_ss *ss, const double *u, double *y) { ns_ss_step_fast(ss, u, y); }
