/* nanoscan RT loop: simulated-stage backend (see ns_rt_sim.h). */
#include "ns_rt_sim.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

static int sim_open(void *ctx, double fs_hz)
{
    ns_rt_sim *s = (ns_rt_sim *)ctx;
    if (!(fs_hz > 0) || fabs(fs_hz * s->cfg->dt_s - 1.0) > 1e-9) return NS_RT_EARG;
    if (ns_stage_reset(&s->st, s->seed) != NS_OK) return NS_RT_EIO;
    s->k = 0;
    s->u_now[0] = s->u_now[1] = s->u_prev[0] = s->u_prev[1] = 0.0;
    s->saturated[0] = s->saturated[1] = 0;
    return NS_RT_OK;
}

static int sim_read(void *ctx, double v[2])
{
    ns_rt_sim *s = (ns_rt_sim *)ctx;
    if (s->k > 0) {
        const double *applied = s->delay ? s->u_prev : s->u_now;
        int sat[2] = {0, 0};
        if (ns_stage_step(&s->st, applied, s->u_dac, sat) != NS_OK) return NS_RT_ERANGE;
        s->saturated[0] += sat[0];
        s->saturated[1] += sat[1];
        s->u_prev[0] = s->u_now[0];
        s->u_prev[1] = s->u_now[1];
    }
    if (ns_stage_sample(&s->st, s->v, s->pos) != NS_OK) return NS_RT_ERANGE;
    v[0] = s->v[0];
    v[1] = s->v[1];
    s->k++;
    return NS_RT_OK;
}

static int sim_write(void *ctx, const double u[2])
{
    ns_rt_sim *s = (ns_rt_sim *)ctx;
    if (!isfinite(u[0]) || !isfinite(u[1])) return NS_RT_ERANGE;
    s->u_now[0] = u[0];
    s->u_now[1] = u[1];
    return NS_RT_OK;
}

static void sim_close(void *ctx)
{
    (void)ctx;
}

int ns_rt_sim_init(ns_rt_sim *s, ns_rt_io *io, const ns_stage_cfg *cfg, uint64_t seed, unsigned flags,
                   int delay)
{
    size_t len;
    if (!s || !io || !cfg) return NS_RT_EARG;
    memset(s, 0, sizeof *s);
    len = ns_stage_work_len(cfg);
    if (len == 0) return NS_RT_EARG;
    s->work = (double *)calloc(len, sizeof(double));
    if (!s->work) return NS_RT_EIO;
    s->cfg = cfg;
    s->seed = seed;
    s->flags = flags;
    s->delay = delay ? 1 : 0;
    if (ns_stage_init(&s->st, cfg, s->work, len, seed, flags) != NS_OK) {
        free(s->work);
        s->work = NULL;
        return NS_RT_EARG;
    }
    io->name = "sim";
    io->ctx = s;
    io->open = sim_open;
    io->read_sensors = sim_read;
    io->write_drives = sim_write;
    io->close = sim_close;
    return NS_RT_OK;
}

void ns_rt_sim_free(ns_rt_sim *s)
{
    if (s && s->work) {
        free(s->work);
        s->work = NULL;
    }
}
