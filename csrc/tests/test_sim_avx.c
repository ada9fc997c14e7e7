/* The AVX build of ns_sim_run (ns_avx.c, chosen when the stage's private avx flag is set) and
 * the SSE2 build give the same bits, and the paired modal controllers (scalar and SSE2 here,
 * AVX inside the AVX loop) give the bits of two ns_modal_step calls, for even and odd numbers
 * of real poles. */
#include <stdlib.h>
#include <string.h>
#include "../src/ns_modal_impl.h"   /* internal header: the paired controller steps */
#include "nanoscan/ns_sim.h"
#include "nanoscan/ns_stage.h"
#include "ns_check.h"

#define NST 7                 /* 1x1, 1x1, 2x2, 3x3 blocks */
#define NMAX 8                /* real poles at most */
#define N 6000

static void modal_coef(int n1, int n2, double s, double *coef) {
    int i;
    for (i = 0; i < n1; ++i) {                       /* phi, b, c */
        coef[3 * i] = 0.5 + 0.45 * sin(1.3 * i + s);
        coef[3 * i + 1] = 0.1 * cos(0.7 * i + s);
        coef[3 * i + 2] = 0.2 * sin(0.4 * i + 2.0 * s) + 0.05;
    }
    for (i = 0; i < n2; ++i) {                       /* a damped rotation */
        double *p = coef + 3 * n1 + 8 * i, r = 0.97 - 0.01 * i, t = 0.3 + 0.2 * i + 0.01 * s;
        p[0] = r * cos(t); p[1] = -r * sin(t); p[2] = r * sin(t); p[3] = r * cos(t);
        p[4] = 0.1; p[5] = -0.05 * s; p[6] = 0.3; p[7] = 0.2 + 0.1 * s;
    }
}

int main(void) {
    static const int sizes[2][2] = {{5, 1}, {6, 2}};
    int cse;
    int bs[4] = {1, 1, 2, 3};
    double phi[1 + 1 + 4 + 9], gamma[2 * NST], cv[2 * NST], cp[2 * NST];
    const double r[5] = {0.0, 0.3, 0.6, 0.9, 1.2}, w[5] = {0.5, 0.1, 0.1, 0.1, 0.1};
    const double ca[3] = {0.01, 0.01, 0.01}, al[3] = {0.1, 0.01, 0.001};
    ns_stage_cfg c;
    int i, a, k;
    memset(&c, 0, sizeof c);
    for (i = 0; i < (int)(sizeof phi / sizeof phi[0]); ++i) phi[i] = 0.3 * sin(1.7 * i + 0.2);
    for (i = 0; i < 2 * NST; ++i) { gamma[i] = cos(0.9 * i); cv[i] = sin(0.37 * i + 1.0); cp[i] = 1e-6 * cos(0.21 * i); }
    c.dt_s = 2.5e-5; c.oversample = 1; c.n_states = NST; c.n_blocks = 4;
    c.block_size = bs; c.phi = phi; c.gamma = gamma; c.c_v = cv; c.c_p = cp;
    c.delay_sub[0] = 2; c.delay_sub[1] = 2; c.drift_decim = 7;
    for (a = 0; a < 2; ++a) {
        ns_axis_cfg *ax = &c.axis[a];
        ax->dac_range_v = 10; ax->dac_lsb_v = 20.0 / 65536; ax->adc_range_v = 10; ax->adc_lsb_v = 20.0 / 65536;
        ax->amp_gain = a ? -20.0 : 20.0; ax->amp_bias_v = 40; ax->v_min = 0; ax->v_max = 100;
        ax->n_play = 5; ax->play_r = r; ax->play_w = w;
        ax->n_creep = 3; ax->creep_a = ca; ax->creep_alpha = al;
        ax->sensor_gain_m_per_v = 2.5e-6; ax->noise_sigma_v = 1e-3;
        ax->drift_rate_m_per_s = 1e-9; ax->drift_phi = 0.999; ax->drift_sigma_m = 1e-9; ax->drift_innov_m = 4e-11;
    }
    for (cse = 0; cse < 2; ++cse) {
        const int n1 = sizes[cse][0], n2 = sizes[cse][1], nc = 3 * NMAX + 16;
        double cx[3 * NMAX + 16], cy[3 * NMAX + 16], xs[2][2][NMAX + 4];
        double pack[NS_MODAL_PAIR_MAX], x2s[2 * NMAX + 8], x2a[2 * NMAX + 8];
        ns_modal mx, my, m1, m2;
        (void)nc;
        modal_coef(n1, n2, 0.0, cx);
        modal_coef(n1, n2, 1.0, cy);
        /* 1. one step of the pair (SSE2, scalar) = two ns_modal_step calls, bit for bit */
        CHECK(ns_modal_init(&m1, n1, n2, cx, 0.01, xs[0][0]) == NS_OK);
        CHECK(ns_modal_init(&m2, n1, n2, cy, -0.02, xs[0][1]) == NS_OK);
        CHECK(ns_modal_pair_ok(&m1, &m2));
        ns_modal_pair_pack(&m1, &m2, pack, x2s);
        memcpy(x2a, x2s, sizeof x2s);
        for (k = 0; k < 2000; ++k) {
            const double e[2] = {sin(0.01 * k) + 0.3 * cos(0.37 * k), cos(0.013 * k) - 0.2 * sin(0.29 * k)};
            double ys[2], ya[2];
            const double y1 = ns_modal_step(&m1, e[0]), y2 = ns_modal_step(&m2, e[1]);
            ns_modal_pair_step_scalar(pack, n1, n2, 0.01, -0.02, x2a, e, ya);
#if NS_SIMD_SSE2
            ns_modal_pair_step_sse2(pack, n1, n2, 0.01, -0.02, x2s, e, ys);
#else
            ns_modal_pair_step_scalar(pack, n1, n2, 0.01, -0.02, x2s, e, ys);
#endif
            if (memcmp(&ys[0], &y1, sizeof y1) || memcmp(&ys[1], &y2, sizeof y2) || memcmp(ys, ya, sizeof ys)) {
                fprintf(stderr, "n1 %d step %d: pair %.17g %.17g scalar %.17g %.17g single %.17g %.17g\n", n1, k, ys[0],
                        ys[1], ya[0], ya[1], y1, y2);
                CHECK(0);
                break;
            }
        }
        /* 2. the whole loop: AVX build = SSE2 build, bit for bit */
        {
            size_t wl = ns_stage_work_len(&c);
            double *wk[2], *out[2][3], *rf = malloc(2 * N * sizeof(double));
            ns_stage st[2];
            ns_sim_stats stats[2];
            int v;
            CHECK(wl > 0);
            if (!rf) return 1;
            for (k = 0; k < N; ++k) { rf[2 * k] = 0.2 * sin(0.003 * k); rf[2 * k + 1] = 0.1 * (k / 500 % 3); }
            for (v = 0; v < 2; ++v) {
                ns_loop loop;
                wk[v] = malloc(wl * sizeof(double));
                for (i = 0; i < 3; ++i) out[v][i] = malloc(2 * N * sizeof(double));
                if (!wk[v] || !out[v][0] || !out[v][1] || !out[v][2]) return 1;
                CHECK(ns_stage_init(&st[v], &c, wk[v], wl, 11, NS_FX_ALL) == NS_OK);
                if (v == 0) st[v].priv.avx = 0;                        /* SSE2 build */
                CHECK(ns_modal_init(&mx, n1, n2, cx, 0.01, xs[1][0]) == NS_OK);
                CHECK(ns_modal_init(&my, n1, n2, cy, -0.02, xs[1][1]) == NS_OK);
                memset(&loop, 0, sizeof loop);
                loop.mx = &mx; loop.my = &my; loop.delay = 1;
                CHECK(ns_sim_run(&st[v], &loop, rf, NULL, N, out[v][0], out[v][1], out[v][2], &stats[v]) == NS_OK);
                CHECK(stats[v].fail_index == N);
            }
            for (i = 0; i < 3; ++i) CHECK(memcmp(out[0][i], out[1][i], 2 * N * sizeof(double)) == 0);
            CHECK(memcmp(stats[0].saturated, stats[1].saturated, sizeof stats[0].saturated) == 0);
            CHECK(out[0][2][2 * (N - 1)] != 0.0);                   /* the loop did act */
            for (v = 0; v < 2; ++v) { free(wk[v]); for (i = 0; i < 3; ++i) free(out[v][i]); }
            free(rf);
        }
    }
    CHECK_DONE("test_sim_avx");
}
