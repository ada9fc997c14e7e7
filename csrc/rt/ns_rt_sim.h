/* nanoscan RT loop: the simulated-stage backend (ns_stage.h in-process). */
#ifndef NANOSCAN_NS_RT_SIM_H
#define NANOSCAN_NS_RT_SIM_H

#include <stdint.h>
#include "nanoscan/ns_stage.h"
#include "ns_rt_io.h"

#ifdef __cplusplus
extern "C" {
#endif

/* Per sample k (the order ns_sim_run uses, so a run reproduces nanoscan.sim.simulate):
 *   read_sensors at k:  for k > 0, ns_stage_step(applied) closes period k-1, where
 *                       applied = u[k-2] with a computation delay (u[-1] = 0), else u[k-1];
 *                       then ns_stage_sample -> v[k], pos[k]
 *   write_drives at k:  records u[k]
 * pos (true position [m]) and u_dac (the DAC value converted) of the last sample are kept
 * for logging. */
typedef struct {
    ns_stage st;
    const ns_stage_cfg *cfg;
    double *work;            /* ns_stage_work_len(cfg) doubles, allocated by ns_rt_sim_init */
    uint64_t seed;
    unsigned flags;
    int delay;               /* 1: one-sample computation delay */
    long k;                  /* samples read */
    double u_now[2], u_prev[2];
    double pos[2], v[2], u_dac[2];
    long saturated[2];
} ns_rt_sim;

/* Allocate the work buffer and fill io (call before the real-time section). */
int ns_rt_sim_init(ns_rt_sim *s, ns_rt_io *io, const ns_stage_cfg *cfg, uint64_t seed, unsigned flags,
                   int delay);
void ns_rt_sim_free(ns_rt_sim *s);

#ifdef __cplusplus
}
#endif
#endif
