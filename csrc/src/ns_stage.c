#include <math.h>
#include <string.h>
#include "nanoscan/ns_stage.h"

static int finite_arr(const double *a, size_t n) {
    size_t i;
    for (i = 0; i < n; ++i)
        if (!isfinite(a[i])) return 0;
    return 1;
}

static int axis_ok(const ns_axis_cfg *a) {
    const double s[] = {a->dac_range_v, a->dac_lsb_v, a->amp_gain, a->amp_bias_v, a->v_min, a->v_max,
                        a->sensor_gain_m_per_v, a->noise_sigma_v, a->adc_range_v, a->adc_lsb_v,
                        a->drift_rate_m_per_s, a->drift_phi, a->drift_sigma_m, a->drift_innov_m};
    if (!finite_arr(s, sizeof s / sizeof s[0])) return 0;
    if (a->dac_range_v <= 0 || a->dac_lsb_v <= 0 || a->adc_range_v <= 0 || a->adc_lsb_v <= 0) return 0;
    if (a->amp_gain == 0 || a->v_min >= a->v_max || a->sensor_gain_m_per_v <= 0) return 0;
    if (a->noise_sigma_v < 0 || a->drift_phi < 0 || a->drift_phi > 1) return 0;
    if (a->n_play < 0 || a->n_creep < 0 || a->n_play > 1024 || a->n_creep > 1024) return 0;
    if (a->n_play > 0 && (!a->play_r || !a->play_w || !finite_arr(a->play_r, (size_t)a->n_play) ||
                          !finite_arr(a->play_w, (size_t)a->n_play)))
        return 0;
    if (a->n_creep > 0 && (!a->creep_a || !a->creep_alpha || !finite_arr(a->creep_a, (size_t)a->n_creep) ||
                           !finite_arr(a->creep_alpha, (size_t)a->n_creep)))
        return 0;
    return 1;
}

static size_t phi_len(const ns_stage_cfg *c) {
    size_t n = 0;
    int b;
    for (b = 0; b < c->n_blocks; ++b) n += (size_t)c->block_size[b] * (size_t)c->block_size[b];
    return n;
}

ns_status ns_stage_check(const ns_stage_cfg *c) {
    int b, sum = 0;
    if (!c) return NS_ERR_ARG;
    if (!(c->dt_s > 0) || !isfinite(c->dt_s)) return NS_ERR_ARG;
    if (c->oversample < 1 || c->oversample > NS_STAGE_MAX_OVERSAMPLE) return NS_ERR_ARG;
    if (c->n_states < 0 || c->n_blocks < 0 || c->n_blocks > c->n_states) return NS_ERR_ARG;
    if (c->n_states > 0 && (!c->block_size || !c->phi || !c->gamma || !c->c_v || !c->c_p)) return NS_ERR_ARG;
    for (b = 0; b < c->n_blocks; ++b) {
        if (c->block_size[b] < 1) return NS_ERR_ARG;
        sum += c->block_size[b];
        if (sum > c->n_states) return NS_ERR_ARG;
    }
    if (sum != c->n_states) return NS_ERR_ARG;
    if (c->n_states > 0) {
        size_t n = (size_t)c->n_states;
        if (!finite_arr(c->phi, phi_len(c)) || !finite_arr(c->gamma, 2 * n) || !finite_arr(c->c_v, 2 * n) ||
            !finite_arr(c->c_p, 2 * n))
            return NS_ERR_ARG;
    }
    if (!finite_arr(c->d_v, 4) || !finite_arr(c->d_p, 4)) return NS_ERR_ARG;
    for (b = 0; b < 2; ++b) {
        if (c->delay_sub[b] < 0 || c->delay_sub[b] > NS_STAGE_MAX_DELAY) return NS_ERR_ARG;
        if (!axis_ok(&c->axis[b])) return NS_ERR_ARG;
    }
    return NS_OK;
}

static int max_block(const ns_stage_cfg *c) {
    int b, m = 0;
    for (b = 0; b < c->n_blocks; ++b)
        if (c->block_size[b] > m) m = c->block_size[b];
    return m;
}

static int ring_len_of(const ns_stage_cfg *c) {
    int d = c->delay_sub[0] > c->delay_sub[1] ? c->delay_sub[0] : c->delay_sub[1];
    return d + 1;
}

size_t ns_stage_work_len(const ns_stage_cfg *c) {
    if (ns_stage_check(c) != NS_OK) return 0;
    return (size_t)c->n_states + (size_t)max_block(c) + 2 * (size_t)ring_len_of(c) +
           (size_t)c->axis[0].n_play + (size_t)c->axis[1].n_play + (size_t)c->axis[0].n_creep +
           (size_t)c->axis[1].n_creep + 1;
}

ns_status ns_stage_init(ns_stage *st, const ns_stage_cfg *cfg, double *work, size_t work_len,
                        uint64_t seed, unsigned flags) {
    size_t need;
    double *p;
    int a;
    if (!st || !work) return NS_ERR_ARG;
    need = ns_stage_work_len(cfg);
    if (need == 0) return NS_ERR_ARG;
    if (work_len < need) return NS_ERR_CAPACITY;
    memset(st, 0, sizeof *st);
    st->cfg = cfg;
    st->flags = flags & NS_FX_ALL;
    p = work;
    st->x = p; p += cfg->n_states;
    st->xn = p; p += max_block(cfg);
    st->ring_len = ring_len_of(cfg);
    st->ring = p; p += 2 * st->ring_len;
    for (a = 0; a < 2; ++a) { st->play[a] = p; p += cfg->axis[a].n_play; }
    for (a = 0; a < 2; ++a) { st->creep[a] = p; p += cfg->axis[a].n_creep; }
    ns_rng_init(&st->rng_noise, 0);
    ns_rng_init(&st->rng_drift, 0);
    return ns_stage_reset(st, seed);
}

ns_status ns_stage_reset(ns_stage *st, uint64_t seed) {
    const ns_stage_cfg *c;
    uint64_t sm = seed;
    int a, i;
    if (!st || !st->cfg) return NS_ERR_ARG;
    c = st->cfg;
    memset(st->x, 0, (size_t)c->n_states * sizeof(double));
    memset(st->ring, 0, 2 * (size_t)st->ring_len * sizeof(double));
    for (a = 0; a < 2; ++a) {
        for (i = 0; i < c->axis[a].n_play; ++i) st->play[a][i] = 0.0;
        for (i = 0; i < c->axis[a].n_creep; ++i) st->creep[a][i] = 0.0;
        st->w[a] = 0.0;
    }
    /* Two independent streams: noise from splitmix64(seed) output 1, drift from output 2. */
    ns_rng_reset(&st->rng_noise, ns_splitmix64_next(&sm));
    ns_rng_reset(&st->rng_drift, ns_splitmix64_next(&sm));
    for (a = 0; a < 2; ++a)
        st->ou[a] = (st->flags & NS_FX_DRIFT) ? c->axis[a].drift_sigma_m * ns_rng_normal(&st->rng_drift) : 0.0;
    st->head = 0;
    st->k = 0;
    st->sampled = 0;
    st->adc_clip = 0;
    return NS_OK;
}

/* Pre-delay sensor outputs s (2) from the state and the held drive. */
static void sensor_out(const ns_stage *st, double *s) {
    const ns_stage_cfg *c = st->cfg;
    const int n = c->n_states;
    const double *x = st->x;
    double s0 = c->d_v[0] * st->w[0] + c->d_v[1] * st->w[1];
    double s1 = c->d_v[2] * st->w[0] + c->d_v[3] * st->w[1];
    int j;
    for (j = 0; j < n; ++j) {
        s0 += c->c_v[j] * x[j];
        s1 += c->c_v[n + j] * x[j];
    }
    s[0] = s0;
    s[1] = s1;
}

static void ring_push(ns_stage *st, const double *s) {
    st->head = (st->head + 1 == st->ring_len) ? 0 : st->head + 1;
    st->ring[st->head] = s[0];
    st->ring[st->ring_len + st->head] = s[1];
}

static double ring_at(const ns_stage *st, int a, int back) {
    int i = st->head - back;
    if (i < 0) i += st->ring_len;
    return st->ring[a * st->ring_len + i];
}

static double quantize(double v, double lsb) { return lsb * floor(v / lsb + 0.5); }

ns_status ns_stage_sample(ns_stage *st, double *v_adc, double *pos_m) {
    const ns_stage_cfg *c;
    double s[2];
    int a;
    if (!st || !st->cfg || st->sampled) return NS_ERR_ARG;
    c = st->cfg;
    sensor_out(st, s);
    if (!isfinite(s[0]) || !isfinite(s[1])) return NS_ERR_NONFINITE;
    ring_push(st, s);
    st->adc_clip = 0;
    for (a = 0; a < 2; ++a) {
        const ns_axis_cfg *ax = &c->axis[a];
        const double t = (double)st->k * c->dt_s;
        double drift = 0.0, v;
        if (st->flags & NS_FX_DRIFT) drift = ax->drift_rate_m_per_s * t + st->ou[a];
        v = ring_at(st, a, c->delay_sub[a]) + drift / ax->sensor_gain_m_per_v;
        if (st->flags & NS_FX_NOISE) v += ax->noise_sigma_v * ns_rng_normal(&st->rng_noise);
        if (st->flags & NS_FX_QUANTIZATION) {
            v = quantize(v, ax->adc_lsb_v);
            if (v > ax->adc_range_v - ax->adc_lsb_v) { v = ax->adc_range_v - ax->adc_lsb_v; st->adc_clip |= 1 << a; }
            if (v < -ax->adc_range_v) { v = -ax->adc_range_v; st->adc_clip |= 1 << a; }
        } else if (st->flags & NS_FX_SATURATION) {
            if (v > ax->adc_range_v) { v = ax->adc_range_v; st->adc_clip |= 1 << a; }
            if (v < -ax->adc_range_v) { v = -ax->adc_range_v; st->adc_clip |= 1 << a; }
        }
        if (v_adc) v_adc[a] = v;
        if (pos_m) {
            const int n = c->n_states;
            const double *cp = c->c_p + (size_t)a * n;
            double p = c->d_p[2 * a] * st->w[0] + c->d_p[2 * a + 1] * st->w[1] + drift;
            int j;
            for (j = 0; j < n; ++j) p += cp[j] * st->x[j];
            pos_m[a] = p;
        }
    }
    if (st->flags & NS_FX_DRIFT)
        for (a = 0; a < 2; ++a)
            st->ou[a] = c->axis[a].drift_phi * st->ou[a] + c->axis[a].drift_innov_m * ns_rng_normal(&st->rng_drift);
    st->sampled = 1;
    return NS_OK;
}

int ns_stage_adc_clipped(const ns_stage *st) { return st ? st->adc_clip : 0; }

/* Actuator of axis a: DAC, amplifier, hysteresis, creep. Returns the drive w (u units). */
static double actuator(ns_stage *st, int a, double u, double *u_dac, int *sat) {
    const ns_axis_cfg *ax = &st->cfg->axis[a];
    const unsigned fl = st->flags;
    double q = u, V, d, h, e;
    int clipped = 0, i;
    if (fl & NS_FX_QUANTIZATION) {
        q = quantize(q, ax->dac_lsb_v);
        if (q > ax->dac_range_v - ax->dac_lsb_v) { q = ax->dac_range_v - ax->dac_lsb_v; clipped = 1; }
        if (q < -ax->dac_range_v) { q = -ax->dac_range_v; clipped = 1; }
    } else if (fl & NS_FX_SATURATION) {
        if (q > ax->dac_range_v) { q = ax->dac_range_v; clipped = 1; }
        if (q < -ax->dac_range_v) { q = -ax->dac_range_v; clipped = 1; }
    }
    if (!(fl & NS_FX_SATURATION)) clipped = 0;   /* quantization alone: DAC codes, no count */
    V = ax->amp_bias_v + ax->amp_gain * q;
    if (fl & NS_FX_SATURATION) {
        if (V > ax->v_max) { V = ax->v_max; clipped = 1; }
        if (V < ax->v_min) { V = ax->v_min; clipped = 1; }
    }
    d = V - ax->amp_bias_v;
    if ((fl & NS_FX_HYSTERESIS) && ax->n_play > 0) {
        double *y = st->play[a];
        h = 0.0;
        for (i = 0; i < ax->n_play; ++i) {
            const double r = ax->play_r[i];
            double yi = y[i];
            if (yi < d - r) yi = d - r;
            if (yi > d + r) yi = d + r;
            y[i] = yi;
            h += ax->play_w[i] * yi;
        }
    } else {
        h = d;
    }
    e = h / ax->amp_gain;
    if ((fl & NS_FX_CREEP) && ax->n_creep > 0) {
        double *z = st->creep[a], c = 0.0;
        for (i = 0; i < ax->n_creep; ++i) {
            z[i] += ax->creep_alpha[i] * (e - z[i]);
            c += ax->creep_a[i] * z[i];
        }
        e += c;
    }
    if (u_dac) u_dac[a] = q;
    if (sat) sat[a] = clipped;
    return e;
}

/* One substep of the block-diagonal linear part: x <- Phi x + Gamma w. */
static void linear_substep(ns_stage *st) {
    const ns_stage_cfg *c = st->cfg;
    const double *phi = c->phi, *g = c->gamma;
    const double w0 = st->w[0], w1 = st->w[1];
    double *x = st->x;
    int b, off = 0;
    for (b = 0; b < c->n_blocks; ++b) {
        const int m = c->block_size[b];
        if (m == 2) {
            const double x0 = x[off], x1 = x[off + 1];
            x[off] = phi[0] * x0 + phi[1] * x1 + g[0] * w0 + g[1] * w1;
            x[off + 1] = phi[2] * x0 + phi[3] * x1 + g[2] * w0 + g[3] * w1;
            phi += 4;
        } else if (m == 1) {
            x[off] = phi[0] * x[off] + g[0] * w0 + g[1] * w1;
            phi += 1;
        } else {
            int i, j;
            double *xn = st->xn;
            for (i = 0; i < m; ++i) {
                double acc = g[2 * i] * w0 + g[2 * i + 1] * w1;
                for (j = 0; j < m; ++j) acc += phi[i * m + j] * x[off + j];
                xn[i] = acc;
            }
            for (i = 0; i < m; ++i) x[off + i] = xn[i];
            phi += (size_t)m * m;
        }
        g += 2 * m;
        off += m;
    }
}

ns_status ns_stage_step(ns_stage *st, const double *u, double *u_dac, int *saturated) {
    int a, j;
    if (!st || !st->cfg || !u || !st->sampled) return NS_ERR_ARG;
    if (!isfinite(u[0]) || !isfinite(u[1])) return NS_ERR_NONFINITE;
    for (a = 0; a < 2; ++a) st->w[a] = actuator(st, a, u[a], u_dac, saturated);
    for (j = 0; j < st->cfg->oversample; ++j) {
        linear_substep(st);
        if (j + 1 < st->cfg->oversample) {   /* intermediate substep: into the delay line */
            double s[2];
            sensor_out(st, s);
            ring_push(st, s);
        }
    }
    st->k++;
    st->sampled = 0;
    return NS_OK;
}
