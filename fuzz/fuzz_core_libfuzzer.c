/* libFuzzer harness of the C core itself (clang -fsanitize=fuzzer,address,undefined; scripts/fuzz_c.sh).
 *
 * Unlike fuzz/fuzz_core.py (atheris through _core, coverage from the Python side), this harness is
 * built with the core's sources, so libFuzzer learns from the C branches and AddressSanitizer
 * and UBSan see every access. Every array the core reads or writes is malloc'ed at exactly the
 * size the API promises, so an access one past it is reported.
 *
 * The first byte chooses the entry point:
 *   0-3  ns_sim_run on a stage cfg built from the input (blocks of any size and order, delays,
 *        oversampling, hysteresis and creep terms, converters, any flags, values that include
 *        0, denormals, huge, nan, inf) with no controller, per-axis ns_ss, ns_modal, or one 2x2 ns_ss;
 *   4    ns_stage_sample / ns_stage_step called in an order the input picks (out of order: NS_ERR_ARG);
 *   5    ns_ss_init / ns_ss_init_hessenberg / ns_ss_step with any sizes;
 *   6    ns_rng: init, reset, uniform, normal, fill_normal.
 * Properties checked (a violation traps, and libFuzzer saves the input):
 *   - a status is one of ns_common.h's;
 *   - ns_sim_run: stats.fail_index <= n; NS_OK implies every output sample is finite and
 *     fail_index == n; NS_ERR_NONFINITE implies the outputs before fail_index are finite;
 *   - ns_rng_uniform in [0, 1), ns_rng_normal finite;
 *   - no memory error, no undefined behaviour (the sanitizers).
 */
#include <math.h>
#ifdef FUZZ_DIAG
#include <stdio.h>
#endif
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "nanoscan/ns_common.h"
#include "nanoscan/ns_modal.h"
#include "nanoscan/ns_rng.h"
#include "nanoscan/ns_sim.h"
#include "nanoscan/ns_ss.h"
#include "nanoscan/ns_stage.h"

#define MAX_N 512          /* samples per run: keeps one input short */
#define MAX_WORK (1u << 18) /* doubles of stage work buffer */

typedef struct {
    const uint8_t *p;
    size_t n;
} rd;

static unsigned u8(rd *r) {
    if (!r->n) return 0;
    r->n--;
    return *r->p++;
}

static int irange(rd *r, int lo, int hi) {      /* uniform-ish in [lo, hi] */
    unsigned v = u8(r) | (u8(r) << 8);
    return lo + (int)(v % (unsigned)(hi - lo + 1));
}

static double dval(rd *r, double scale) {
    static const double special[] = {0.0, -0.0, 1.0, -1.0, 1e-300, 5e-324, 1e300, 1.7976931348623157e308,
                                     NAN, INFINITY, -INFINITY, 2.5e-5, 0.5, 1e-9};
    unsigned k = u8(r);
    if (k < 16) return special[k % (sizeof special / sizeof special[0])];
    if (k < 32) {                                   /* any bit pattern */
        uint64_t b = 0;
        double d;
        for (int i = 0; i < 8; ++i) b |= (uint64_t)u8(r) << (8 * i);
        memcpy(&d, &b, sizeof d);
        return d;
    }
    return scale * ((double)irange(r, -32768, 32767) / 32768.0);
}

static double *darr(rd *r, size_t n, double scale) {   /* exactly n doubles (NULL when n == 0) */
    double *a = n ? malloc(n * sizeof *a) : NULL;
    for (size_t i = 0; i < n; ++i) a[i] = dval(r, scale);
    return a;
}

#define CHECK(c) do { if (!(c)) __builtin_trap(); } while (0)

static int valid_status(ns_status s) {
    return s == NS_OK || s == NS_ERR_ARG || s == NS_ERR_NONFINITE || s == NS_ERR_CAPACITY;
}

typedef struct {             /* everything one stage cfg owns, freed together */
    ns_stage_cfg c;
    int *bs;
    double *phi, *gamma, *cv, *cp, *play[2][2], *creep[2][2];
} stage_buf;

static void axis_cfg(rd *r, ns_axis_cfg *a, double *play[2], double *creep[2]) {
    a->dac_range_v = u8(r) < 200 ? 10.0 : dval(r, 20.0);
    a->dac_lsb_v = u8(r) < 200 ? 20.0 / 65536 : dval(r, 1e-2);
    a->amp_gain = u8(r) < 200 ? 15.0 : dval(r, 30.0);
    a->amp_bias_v = dval(r, 100.0);
    a->v_min = u8(r) < 200 ? -30.0 : dval(r, 200.0);
    a->v_max = u8(r) < 200 ? 180.0 : dval(r, 200.0);
    a->n_play = irange(r, -1, 12);
    play[0] = darr(r, a->n_play > 0 ? (size_t)a->n_play : 0, 5.0);
    play[1] = darr(r, a->n_play > 0 ? (size_t)a->n_play : 0, 1.0);
    a->play_r = play[0];
    a->play_w = play[1];
    a->n_creep = irange(r, -1, 6);
    creep[0] = darr(r, a->n_creep > 0 ? (size_t)a->n_creep : 0, 0.2);
    creep[1] = darr(r, a->n_creep > 0 ? (size_t)a->n_creep : 0, 1.0);
    a->creep_a = creep[0];
    a->creep_alpha = creep[1];
    a->sensor_gain_m_per_v = u8(r) < 200 ? 2.5e-6 : dval(r, 1e-5);
    a->noise_sigma_v = u8(r) < 128 ? 0.0 : dval(r, 1e-2);
    a->adc_range_v = u8(r) < 200 ? 10.0 : dval(r, 20.0);
    a->adc_lsb_v = u8(r) < 200 ? 20.0 / 65536 : dval(r, 1e-2);
    a->drift_rate_m_per_s = dval(r, 1e-8);
    a->drift_phi = u8(r) < 200 ? 0.999 : dval(r, 1.0);
    a->drift_sigma_m = dval(r, 1e-9);
    a->drift_innov_m = dval(r, 1e-10);
}

static void stage_build(rd *r, stage_buf *b) {
    ns_stage_cfg *c = &b->c;
    int n_states = 0, sq = 0;
    memset(b, 0, sizeof *b);
    c->dt_s = u8(r) < 200 ? 2.5e-5 : dval(r, 1e-3);
    c->oversample = irange(r, -1, 6);
    c->n_blocks = irange(r, 0, 8);
    b->bs = malloc((size_t)(c->n_blocks ? c->n_blocks : 1) * sizeof *b->bs);
    for (int i = 0; i < c->n_blocks; ++i) {
        int s = irange(r, 0, 4);
        if (u8(r) < 240 && i && s < b->bs[i - 1]) s = b->bs[i - 1];   /* mostly valid: non-decreasing */
        b->bs[i] = s;
        n_states += s > 0 ? s : 0;
        sq += s > 0 ? s * s : 0;
    }
    c->n_states = u8(r) < 240 ? n_states : irange(r, -1, 20);
    c->block_size = b->bs;
    b->phi = darr(r, (size_t)sq, 1.0);
    b->gamma = darr(r, 2 * (size_t)n_states, 1.0);
    b->cv = darr(r, 2 * (size_t)n_states, 1.0);
    b->cp = darr(r, 2 * (size_t)n_states, 1e-6);
    c->phi = b->phi;
    c->gamma = b->gamma;
    c->c_v = b->cv;
    c->c_p = b->cp;
    for (int i = 0; i < 4; ++i) {
        c->d_v[i] = dval(r, 1.0);
        c->d_p[i] = dval(r, 1e-6);
    }
    for (int a = 0; a < 2; ++a) c->delay_sub[a] = u8(r) < 230 ? irange(r, 0, 40) : irange(r, -5, NS_STAGE_MAX_DELAY + 5);
    c->drift_decim = irange(r, -1, 50);
    for (int a = 0; a < 2; ++a) axis_cfg(r, &c->axis[a], b->play[a], b->creep[a]);
}

static void stage_free(stage_buf *b) {
    free(b->bs); free(b->phi); free(b->gamma); free(b->cv); free(b->cp);
    for (int a = 0; a < 2; ++a)
        for (int j = 0; j < 2; ++j) { free(b->play[a][j]); free(b->creep[a][j]); }
}

/* A stage bound to a work buffer of exactly ns_stage_work_len doubles; NULL work when invalid. */
static double *stage_init(rd *r, stage_buf *b, ns_stage *st) {
    size_t len;
    double *work;
    ns_status s;
    stage_build(r, b);
    len = ns_stage_work_len(&b->c);
    CHECK(valid_status(ns_stage_check(&b->c)));
    if (!len || len > MAX_WORK) return NULL;
    work = malloc(len * sizeof *work);
    s = ns_stage_init(st, &b->c, work, len, ((uint64_t)u8(r) << 8) | u8(r), (unsigned)irange(r, 0, 0xFF));
    CHECK(valid_status(s));
    if (s != NS_OK) { free(work); return NULL; }
    return work;
}

typedef struct {             /* one SISO or MIMO ns_ss with its arrays */
    ns_ss ss;
    double *A, *B, *C, *D, *x, *w;
} ss_buf;

static ns_status ss_build(rd *r, ss_buf *k, int nu, int ny) {
    int nx = irange(r, 0, 6);
    memset(k, 0, sizeof *k);
    k->A = darr(r, (size_t)nx * nx, 0.5);
    k->B = darr(r, (size_t)nx * nu, 1.0);
    k->C = darr(r, (size_t)ny * nx, 1.0);
    k->D = darr(r, (size_t)ny * nu, 1.0);
    k->x = nx ? malloc((size_t)nx * sizeof *k->x) : NULL;
    k->w = nx ? malloc((size_t)nx * sizeof *k->w) : NULL;
    if (u8(r) & 1) return ns_ss_init_hessenberg(&k->ss, nx, nu, ny, k->A, k->B, k->C, k->D, k->x, k->w);
    return ns_ss_init(&k->ss, nx, nu, ny, k->A, k->B, k->C, k->D, k->x, k->w);
}

static void ss_free(ss_buf *k) { free(k->A); free(k->B); free(k->C); free(k->D); free(k->x); free(k->w); }

typedef struct {
    ns_modal m;
    double *coef, *x;
} modal_buf;

static ns_status modal_build(rd *r, modal_buf *k) {
    int n1 = irange(r, 0, 4), n2 = irange(r, 0, 4);
    k->coef = darr(r, 3 * (size_t)n1 + 8 * (size_t)n2, 0.5);
    k->x = (n1 + 2 * n2) ? malloc((size_t)(n1 + 2 * n2) * sizeof *k->x) : NULL;
    return ns_modal_init(&k->m, n1, n2, k->coef, dval(r, 1.0), k->x);
}

static void check_run(ns_status s, const ns_sim_stats *stats, size_t n, const double *pos, const double *mv,
                      const double *ud) {
    size_t good;
    CHECK(valid_status(s));
    if (s == NS_ERR_ARG || s == NS_ERR_CAPACITY) return;
    CHECK(stats->fail_index <= n);
    if (s == NS_OK) CHECK(stats->fail_index == n);
    good = s == NS_OK ? n : stats->fail_index;
    for (size_t i = 0; i < 2 * good; ++i) {
#ifdef FUZZ_DIAG
        if (!(isfinite(pos[i]) && isfinite(mv[i]) && isfinite(ud[i])))
            fprintf(stderr, "status %d, sample %zu axis %zu of n %zu (fail_index %zu): pos %g meas %g u_dac %g\n",
                    (int)s, i / 2, i % 2, n, stats->fail_index, pos[i], mv[i], ud[i]);
#endif
        CHECK(isfinite(pos[i]) && isfinite(mv[i]) && isfinite(ud[i]));
    }
}

static void fuzz_sim(rd *r, int mode) {
    stage_buf b;
    ns_stage st;
    ss_buf k[2];
    modal_buf m[2] = {{{0}, NULL, NULL}, {{0}, NULL, NULL}};
    ns_loop loop;
    ns_sim_stats stats;
    double *work = stage_init(r, &b, &st);
    size_t n = (size_t)irange(r, 0, MAX_N);
    double *ref = u8(r) & 1 ? darr(r, 2 * n, 1.0) : NULL, *uff = u8(r) & 1 ? darr(r, 2 * n, 1.0) : NULL;
    double *pos = malloc((2 * n + 1) * sizeof *pos), *mv = malloc((2 * n + 1) * sizeof *mv);
    double *ud = malloc((2 * n + 1) * sizeof *ud);
    int ok = 1;
    memset(&loop, 0, sizeof loop);
    memset(k, 0, sizeof k);
    loop.delay = (int)(u8(r) & 1);
    if (mode == 1) {
        ok = ss_build(r, &k[0], 1, 1) == NS_OK;
        ok = (ss_build(r, &k[1], 1, 1) == NS_OK) && ok;
        loop.kx = &k[0].ss;
        loop.ky = &k[1].ss;
    } else if (mode == 2) {
        ok = modal_build(r, &m[0]) == NS_OK;
        ok = (modal_build(r, &m[1]) == NS_OK) && ok;
        loop.mx = &m[0].m;
        loop.my = &m[1].m;
    } else if (mode == 3) {
        ok = ss_build(r, &k[0], 2, 2) == NS_OK;
        loop.kxy = &k[0].ss;
    }
    if (work && ok) {
        ns_status s = ns_sim_run(&st, mode ? &loop : NULL, ref, uff, n, pos, mv, ud, &stats);
        check_run(s, &stats, n, pos, mv, ud);
        if (u8(r) & 1) {            /* a second run from where the first ended, after a reset */
            CHECK(ns_stage_reset(&st, 7) == NS_OK);
            check_run(ns_sim_run(&st, mode ? &loop : NULL, ref, uff, n, pos, mv, ud, &stats), &stats, n, pos, mv, ud);
        }
    }
    ss_free(&k[0]); ss_free(&k[1]);
    free(m[0].coef); free(m[0].x); free(m[1].coef); free(m[1].x);
    free(ref); free(uff); free(pos); free(mv); free(ud); free(work);
    stage_free(&b);
}

static void fuzz_steps(rd *r) {
    stage_buf b;
    ns_stage st;
    double *work = stage_init(r, &b, &st);
    int calls = irange(r, 0, 256);
    for (int i = 0; work && i < calls && r->n; ++i) {
        double v[2], p[2], u[2] = {dval(r, 5.0), dval(r, 5.0)}, q[2];
        int sat[2];
        ns_status s = (u8(r) & 3) ? ns_stage_sample(&st, (u8(r) & 1) ? v : NULL, (u8(r) & 1) ? p : NULL)
                                  : NS_OK;
        CHECK(valid_status(s));
        s = ns_stage_step(&st, u, (u8(r) & 1) ? q : NULL, (u8(r) & 1) ? sat : NULL);
        CHECK(valid_status(s));
        CHECK(ns_stage_adc_clipped(&st) >= 0 && ns_stage_adc_clipped(&st) <= 3);
    }
    free(work);
    stage_free(&b);
}

static void fuzz_ss(rd *r) {
    ss_buf k;
    int nu = irange(r, -1, NS_SS_MAX_IO + 1), ny = irange(r, -1, NS_SS_MAX_IO + 1);
    ns_status s = ss_build(r, &k, nu > 0 ? nu : 1, ny > 0 ? ny : 1);
    CHECK(valid_status(s));
    if (s == NS_OK) {
        double u[NS_SS_MAX_IO + 2], y[NS_SS_MAX_IO + 2];
        for (int i = 0, steps = irange(r, 0, 64); i < steps; ++i) {
            for (int j = 0; j < NS_SS_MAX_IO + 2; ++j) u[j] = dval(r, 1.0);
            ns_ss_step(&k.ss, u, y);
        }
        CHECK(ns_ss_reset(&k.ss) == NS_OK);
    }
    ss_free(&k);
}

static void fuzz_rng(rd *r) {
    static ns_rng g;
    uint64_t seed = 0;
    for (int i = 0; i < 8; ++i) seed |= (uint64_t)u8(r) << (8 * i);
    CHECK(ns_rng_init(&g, seed) == NS_OK);
    for (int i = 0, n = irange(r, 0, 512); i < n; ++i) {
        double x = ns_rng_uniform(&g), z = ns_rng_normal(&g);
        CHECK(x >= 0.0 && x < 1.0 && isfinite(z));
    }
    {
        size_t n = (size_t)irange(r, 0, 1024);
        double *out = malloc((n + 1) * sizeof *out);
        CHECK(ns_rng_fill_normal(&g, n ? out : NULL, n) == NS_OK || n == 0);
        for (size_t i = 0; i < n; ++i) CHECK(isfinite(out[i]));
        free(out);
    }
    CHECK(ns_rng_reset(&g, seed ^ 1u) == NS_OK);
    (void)ns_rng_next_u64(&g);
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size) {
    rd r = {data, size};
    unsigned op = u8(&r) % 7;
    if (op <= 3) fuzz_sim(&r, (int)op);
    else if (op == 4) fuzz_steps(&r);
    else if (op == 5) fuzz_ss(&r);
    else fuzz_rng(&r);
    return 0;
}
