/* nanoscan: N controller samples of the stage in a digital loop (ns_sim_run).
 *
 * At each sample k = 0..n-1 (T = cfg->dt_s):
 *     ns_stage_sample           -> v[k] (ADC, sensor volts), p[k] (true position, m)
 *     e[k]  = r[k] - v[k]                          (r: targets in sensor volts = r_m / sensor gain)
 *     c[k]  = uff[k] + K e[k]      (K: per-axis SISO kx, ky (ns_ss) or mx, my (ns_modal), or one 2x2 kxy; none = open loop)
 *     applied at k:  c[k]     if the loop has no computation delay,
 *                    c[k - 1] with NS_FX_DELAY (c[-1] = 0: the actuators rest at their bias)
 *     ns_stage_step(applied)    -> u_dac[k] (the DAC value actually converted)
 * K is evaluated as y = C x + D e, x <- A x + B e (ns_ss.h). Outputs pos, meas_v, u_dac are
 * n x 2 row-major arrays (x, y per row); r, uff may be NULL (zeros).
 * Status: NS_ERR_NONFINITE when the stage output or the controller output stops being finite;
 * *fail_index is then the sample where it happened (outputs are valid before it).
 * Supervision (loop->diverge_hold = H > 0): the run is cut into blocks of H samples; it stops
 * with NS_DIVERGED at the last sample k of the first block in which an axis a was saturated
 * (DAC range or actuator limit), or had |e_a| > diverge_err_v[a] (when that is > 0), for at
 * least half of the samples (x checked before y); stats->fail_index = k, stats->diverged_axis
 * = a (0: x, 1: y), stats->diverged_cause = NS_DIVERGED_SATURATED (checked first) or
 * NS_DIVERGED_ENVELOPE. Outputs are valid up to and including sample k. O(1) per sample.
 */
#ifndef NANOSCAN_NS_SIM_H
#define NANOSCAN_NS_SIM_H

#include <stddef.h>
#include "nanoscan/ns_common.h"
#include "nanoscan/ns_modal.h"
#include "nanoscan/ns_ss.h"
#include "nanoscan/ns_stage.h"

#ifdef __cplusplus
extern "C" {
#endif

typedef struct {
    ns_ss *kx, *ky;      /* per-axis SISO controllers (both or neither) */
    ns_modal *mx, *my;   /* or per-axis SISO controllers in modal form (both or neither) */
    ns_ss *kxy;          /* or one 2-in 2-out controller */
    int delay;           /* 1: one-sample computation delay */
    long diverge_hold;   /* supervision: block length in samples (0: off) */
    double diverge_err_v[2]; /* supervision: error envelope per axis [V] (<= 0: saturation only) */
} ns_loop;

enum { NS_DIVERGED_NONE = 0, NS_DIVERGED_SATURATED = 1, NS_DIVERGED_ENVELOPE = 2 };

typedef struct {
    size_t fail_index;        /* sample of a non-finite value or of the divergence (n if none) */
    long saturated[2];        /* samples where DAC range or actuator limits clipped */
    long adc_clipped[2];      /* samples where the ADC range clipped */
    int diverged_axis;        /* NS_DIVERGED: the axis (0 x, 1 y); -1 otherwise */
    int diverged_cause;       /* NS_DIVERGED_* */
} ns_sim_stats;

/* Run n samples from the stage's current state (call ns_stage_reset first for a fresh run). */
ns_status ns_sim_run(ns_stage *st, const ns_loop *loop, const double *r, const double *uff, size_t n,
                     double *pos, double *meas_v, double *u_dac, ns_sim_stats *stats);

#ifdef __cplusplus
}
#endif
#endif
