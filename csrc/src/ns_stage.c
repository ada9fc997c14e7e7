#include "ns_simd.h"       /* first: compiler settings, SIMD builds */
#include <math.h>
#include <string.h>
#include "nanoscan/ns_stage.h"
#include "ns_kernels.h"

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
    if (c->drift_decim < 1 || c->drift_decim > 1000000) return NS_ERR_ARG;
    if (c->n_states < 0 || c->n_blocks < 0 || c->n_blocks > c->n_states) return NS_ERR_ARG;
    if (c->n_states > 0 && (!c->block_size || !c->phi || !c->gamma || !c->c_v || !c->c_p)) return NS_ERR_ARG;
    for (b = 0; b < c->n_blocks; ++b) {
        if (c->block_size[b] < 1) return NS_ERR_ARG;
        if (b > 0 && c->block_size[b] < c->block_size[b - 1]) return NS_ERR_ARG;   /* sorted by size */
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

static int count_blocks(const ns_stage_cfg *c, int size) {
    int b, n = 0;
    for (b = 0; b < c->n_blocks; ++b) n += c->block_size[b] == size;
    return n;
}

static int ring_len_of(const ns_stage_cfg *c) {
    int d = c->delay_sub[0] > c->delay_sub[1] ? c->delay_sub[0] : c->delay_sub[1];
    return d + 1;
}

/* Repack the 1x1 and 2x2 blocks (they come first: blocks are sorted by size) into one
 * contiguous stream, in the order the substep reads them:
 *   1x1: phi, g_x, g_y, cv_x phi, cv_y phi, cp_x phi, cp_y phi
 *        (only when n1 is odd; for even n1 the 1x1 blocks go in twos as 2x2 blocks with a
 *        diagonal Phi, ahead of the 2x2 blocks)
 *   2x2, as 8 coefficient pairs (one SSE2 register each):
 *        (phi00, phi10), (phi01, phi11), (g0x, g1x), (g0y, g1y),
 *        (fv_x0, fv_y0), (fv_x1, fv_y1), (fp_x0, fp_y0), (fp_x1, fp_y1)
 *        where phi_ij, g_ia are the block's entries and f = C Phi the output weights of
 *        its state j before the step (C: c_v, c_p of the block). Blocks go in twos: pair q of block 2m, then pair q of
 *        block 2m + 1 (4 doubles, one AVX register), q = 0..7; an odd last block alone. */
/* Write 16 coefficients (8 pairs) of one 2x2 kernel block at pk, pair q at pk + q stride. */
static void put_2x2(const double *v, double *pk, int stride) {
    int q;
    for (q = 0; q < 8; ++q) { pk[q * stride] = v[2 * q]; pk[q * stride + 1] = v[2 * q + 1]; }
}

/* Coefficients of kernel block kb: a 2x2 block of the cfg, or (the first n1/2 kernel blocks,
 * when n1 is even) two 1x1 blocks as one 2x2 block with a diagonal Phi. */
static void kernel_block(const ns_stage_cfg *c, int n1, int npseudo, int kb, double *v) {
    const int n = c->n_states;
    if (kb < npseudo) {
        const int i = 2 * kb;
        const double pa = c->phi[i], pb = c->phi[i + 1], *g = c->gamma + 2 * i;
        const double w[16] = {pa, 0.0, 0.0, pb, g[0], g[2], g[1], g[3],
                              c->c_v[i] * pa, c->c_v[n + i] * pa, c->c_v[i + 1] * pb, c->c_v[n + i + 1] * pb,
                              c->c_p[i] * pa, c->c_p[n + i] * pa, c->c_p[i + 1] * pb, c->c_p[n + i + 1] * pb};
        memcpy(v, w, sizeof w);
    } else {
        const int b = kb - npseudo, off = n1 + 2 * b;
        const double *ph = c->phi + n1 + 4 * b, *g = c->gamma + 2 * off;
        const double *cvx = c->c_v + off, *cvy = c->c_v + n + off, *cpx = c->c_p + off, *cpy = c->c_p + n + off;
        /* output weights of the state before the step: C Phi (column j = 0, 1) */
        const double w[16] = {ph[0], ph[2], ph[1], ph[3], g[0], g[2], g[1], g[3],
                              cvx[0] * ph[0] + cvx[1] * ph[2], cvy[0] * ph[0] + cvy[1] * ph[2],
                              cvx[0] * ph[1] + cvx[1] * ph[3], cvy[0] * ph[1] + cvy[1] * ph[3],
                              cpx[0] * ph[0] + cpx[1] * ph[2], cpy[0] * ph[0] + cpy[1] * ph[2],
                              cpx[0] * ph[1] + cpx[1] * ph[3], cpy[0] * ph[1] + cpy[1] * ph[3]};
        memcpy(v, w, sizeof w);
    }
}

static void pack_blocks(ns_stage *st) {
    const ns_stage_cfg *c = st->cfg;
    const int n = c->n_states, npseudo = st->priv.n1 % 2 == 0 ? st->priv.n1 / 2 : 0;
    double *pk = st->priv.pack, v[16], v2[16];
    int b, off = 0;
    st->priv.n1s = npseudo ? 0 : st->priv.n1;
    st->priv.n2k = npseudo + st->priv.n2;
    for (b = 0; b < st->priv.n1s; ++b, ++off) {
        *pk++ = c->phi[off];
        *pk++ = c->gamma[2 * off];
        *pk++ = c->gamma[2 * off + 1];
        *pk++ = c->c_v[off] * c->phi[off];
        *pk++ = c->c_v[n + off] * c->phi[off];
        *pk++ = c->c_p[off] * c->phi[off];
        *pk++ = c->c_p[n + off] * c->phi[off];
    }
    for (b = 0; b + 1 < st->priv.n2k; b += 2, pk += 32) {
        kernel_block(c, st->priv.n1, npseudo, b, v);
        kernel_block(c, st->priv.n1, npseudo, b + 1, v2);
        put_2x2(v, pk, 4);
        put_2x2(v2, pk + 2, 4);
    }
    if (b < st->priv.n2k) {
        kernel_block(c, st->priv.n1, npseudo, b, v);
        put_2x2(v, pk, 2);
    }
    /* the drive's share of the outputs at the end of the step: D + sum C_b Gamma_b (1x1, 2x2) */
    {
        int a, j, i;
        for (a = 0; a < 2; ++a)
            for (j = 0; j < 2; ++j) {
                double hv = c->d_v[2 * a + j], hp = c->d_p[2 * a + j];
                for (i = 0; i < st->priv.n1 + 2 * st->priv.n2; ++i) {
                    hv += c->c_v[a * n + i] * c->gamma[2 * i + j];
                    hp += c->c_p[a * n + i] * c->gamma[2 * i + j];
                }
                st->priv.hw_v[2 * j + a] = hv;          /* column-major: (x, y) pairs per input */
                st->priv.hw_p[2 * j + a] = hp;
            }
    }
}

/* Creep terms per axis in the interleaved form: the larger count, rounded up to even. */
static int max_creep(const ns_stage_cfg *c) {
    const int m = c->axis[0].n_creep > c->axis[1].n_creep ? c->axis[0].n_creep : c->axis[1].n_creep;
    return m + (m & 1);
}

size_t ns_stage_work_len(const ns_stage_cfg *c) {
    if (ns_stage_check(c) != NS_OK) return 0;
    return (size_t)c->n_states + (size_t)max_block(c) + 2 * (size_t)ring_len_of(c) +
           8 * (size_t)count_blocks(c, 1) + 16 * (size_t)count_blocks(c, 2) +
           (size_t)c->axis[0].n_play + (size_t)c->axis[1].n_play + 6 * (size_t)max_creep(c) +
           2 * ((size_t)c->axis[0].n_play + 1) +
           2 * ((size_t)c->axis[1].n_play + 1) + 1;
}

/* The interleaved creep coefficients (terms 2m, 2m + 1: (beta_x, beta_y) of both, then
 * (gamma_x, gamma_y) of both; padding: beta = 1, gamma = 0) and their gamma sums. */
static void init_creep(ns_stage_private *pr, const ns_stage_cfg *cfg) {
    int i, a;
    pr->creep_gsum[0] = pr->creep_gsum[1] = 0.0;
    for (i = 0; i < pr->n_creep2; ++i)
        for (a = 0; a < 2; ++a) {
            const ns_axis_cfg *ax = &cfg->axis[a];
            const int on = i < ax->n_creep;
            double *cb = pr->creep_c + 8 * (i / 2) + 2 * (i & 1) + a;
            cb[0] = on ? 1.0 - ax->creep_alpha[i] : 1.0;
            cb[4] = on ? ax->creep_a[i] * ax->creep_alpha[i] : 0.0;
            pr->creep_gsum[a] += cb[4];
        }
}

/* Prefix sums of the play weights (lazy hysteresis) of both axes, from p; returns the end. */
static double *init_play(ns_stage_private *pr, const ns_stage_cfg *cfg, double *p) {
    int a, j;
    for (a = 0; a < 2; ++a) {
        const ns_axis_cfg *ax = &cfg->axis[a];
        pr->play_wsum[a] = p; p += ax->n_play + 1;
        pr->play_wrsum[a] = p; p += ax->n_play + 1;
        pr->play_wsum[a][0] = pr->play_wrsum[a][0] = 0.0;
        pr->hyst_lazy[a] = 1;
        for (j = 0; j < ax->n_play; ++j) {
            pr->play_wsum[a][j + 1] = pr->play_wsum[a][j] + ax->play_w[j];
            pr->play_wrsum[a][j + 1] = pr->play_wrsum[a][j] + ax->play_w[j] * ax->play_r[j];
            if (ax->play_r[j] < 0 || (j > 0 && ax->play_r[j] < ax->play_r[j - 1])) pr->hyst_lazy[a] = 0;
        }
    }
    return p;
}

ns_status ns_stage_init(ns_stage *st, const ns_stage_cfg *cfg, double *work, size_t work_len,
                        uint64_t seed, unsigned flags) {
    ns_stage_private *pr;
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
    pr = &st->priv;
    p = work;
    pr->x = p; p += cfg->n_states;
    pr->xn = p; p += max_block(cfg);
    pr->ring_len = ring_len_of(cfg);
    pr->ring = p; p += 2 * pr->ring_len;
    for (a = 0; a < 2; ++a) { pr->play[a] = p; p += cfg->axis[a].n_play; }
    pr->n_creep2 = max_creep(cfg);
    pr->creep_z = p; p += 2 * pr->n_creep2;
    pr->creep_c = p; p += 4 * pr->n_creep2;
    init_creep(pr, cfg);
    p = init_play(pr, cfg, p);
    pr->n1 = count_blocks(cfg, 1);
    pr->n2 = count_blocks(cfg, 2);
    pr->pack = p;                      /* 7 per lone 1x1 block, 16 per pair of them, 16 per 2x2 */
    pack_blocks(st);
    pr->avx = ns_simd_cpu_avx();
    ns_rng_init(&pr->rng_noise, 0);
    ns_rng_init(&pr->rng_drift, 0);
    return ns_stage_reset(st, seed);
}

ns_status ns_stage_reset(ns_stage *st, uint64_t seed) {
    const ns_stage_cfg *c;
    uint64_t sm = seed;
    int a, i;
    if (!st || !st->cfg) return NS_ERR_ARG;
    c = st->cfg;
    memset(st->priv.x, 0, (size_t)c->n_states * sizeof(double));
    memset(st->priv.ring, 0, 2 * (size_t)st->priv.ring_len * sizeof(double));
    for (a = 0; a < 2; ++a) {
        for (i = 0; i < c->axis[a].n_play; ++i) st->priv.play[a][i] = 0.0;
        st->priv.w[a] = 0.0;
        st->priv.hyst_p[a] = st->priv.hyst_s[a] = 0;
        st->priv.hyst_d[a] = st->priv.hyst_tail[a] = st->priv.hyst_h[a] = st->priv.hyst_gw[a] = st->priv.hyst_c[a] = 0.0;
    }
    /* Two independent streams: noise from splitmix64(seed) output 1, drift from output 2. */
    ns_rng_reset(&st->priv.rng_noise, ns_splitmix64_next(&sm));
    ns_rng_reset(&st->priv.rng_drift, ns_splitmix64_next(&sm));
    for (a = 0; a < 2; ++a) {
        st->priv.ou[a] = st->priv.ou_next[a] = st->priv.ou_slope[a] = 0.0;
        if (st->flags & NS_FX_DRIFT) st->priv.ou[a] = c->axis[a].drift_sigma_m * ns_rng_normal(&st->priv.rng_drift);
    }
    if (st->flags & NS_FX_DRIFT) ns_stage_drift_knot(st);
    for (i = 0; i < 2 * st->priv.n_creep2; ++i) st->priv.creep_z[i] = 0.0;
    st->priv.out[0] = st->priv.out[1] = st->priv.out[2] = st->priv.out[3] = 0.0;
    for (a = 0; a < 2; ++a) {
        st->priv.inv_dac_lsb[a] = 1.0 / c->axis[a].dac_lsb_v;
        st->priv.inv_adc_lsb[a] = 1.0 / c->axis[a].adc_lsb_v;
        st->priv.inv_gain[a] = 1.0 / c->axis[a].amp_gain;
        st->priv.inv_sensor_gain[a] = 1.0 / c->axis[a].sensor_gain_m_per_v;
        st->priv.act_lsb[a] = c->axis[a].dac_lsb_v;
        st->priv.act_qhi[a] = c->axis[a].dac_range_v - c->axis[a].dac_lsb_v;
        st->priv.act_hi[a] = c->axis[a].dac_range_v;
        st->priv.act_lo[a] = -c->axis[a].dac_range_v;
        st->priv.act_gain[a] = c->axis[a].amp_gain;
        st->priv.act_bias[a] = c->axis[a].amp_bias_v;
        st->priv.act_vmin[a] = c->axis[a].v_min;
        st->priv.act_vmax[a] = c->axis[a].v_max;
        st->priv.adc_lsb[a] = c->axis[a].adc_lsb_v;
        st->priv.adc_qhi[a] = c->axis[a].adc_range_v - c->axis[a].adc_lsb_v;
        st->priv.adc_hi[a] = c->axis[a].adc_range_v;
        st->priv.adc_lo[a] = -c->axis[a].adc_range_v;
        st->priv.drift_rate[a] = c->axis[a].drift_rate_m_per_s;
        st->priv.noise_sigma[a] = c->axis[a].noise_sigma_v;
    }
    st->priv.ou_j = 0;
    st->priv.head = 0;
    st->k = 0;
    st->priv.sampled = 0;
    st->priv.adc_clip = 0;
    return NS_OK;
}

ns_status ns_stage_sample(ns_stage *st, double *v_adc, double *pos_m) {
    double v[2], p[2];
    ns_status s;
    if (!st || !st->cfg || st->priv.sampled) return NS_ERR_ARG;
    s = ns_stage_sample_fast(st, v, p);
    if (s != NS_OK) return s;
    if (v_adc) { v_adc[0] = v[0]; v_adc[1] = v[1]; }
    if (pos_m) { pos_m[0] = p[0]; pos_m[1] = p[1]; }
    return NS_OK;
}

int ns_stage_adc_clipped(const ns_stage *st) { return st ? st->priv.adc_clip : 0; }

ns_status ns_stage_step(ns_stage *st, const double *u, double *u_dac, int *saturated) {
    double q[2];
    int sat[2];
    if (!st || !st->cfg || !u || !st->priv.sampled) return NS_ERR_ARG;
    if (!isfinite(u[0]) || !isfinite(u[1])) return NS_ERR_NONFINITE;
    if (ns_simd_use_avx(st))
        ns_stage_step_avx(st, u, q, sat);
    else
        ns_stage_step_fast(st, u, q, sat);
    if (u_dac) { u_dac[0] = q[0]; u_dac[1] = q[1]; }
    if (saturated) { saturated[0] = sat[0]; saturated[1] = sat[1]; }
    return NS_OK;
}
