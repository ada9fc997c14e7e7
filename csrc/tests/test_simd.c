/* The builds of the stage's step paths give bit-identical results (same operations, same
 * order of additions): the library's AVX build of ns_stage_step (ns_avx.c, where the CPU
 * has AVX), its SSE2 build (ns_stage.c), and the scalar kernels (this file, built with
 * NS_NO_SIMD). */
#define NS_NO_SIMD 1
#include <stdlib.h>
#include <string.h>
#include "../src/ns_kernels.h"   /* internal header: the scalar paths */
#include "ns_check.h"

#define NS1 2
#define NS2 3
#define NSTATES (NS1 + 2 * NS2 + 3)

int main(void) {
    int bs[NS1 + NS2 + 1];
    double phi[NS1 + 4 * NS2 + 9], gamma[2 * NSTATES], cv[2 * NSTATES], cp[2 * NSTATES];
    const double r[5] = {0.0, 0.3, 0.6, 0.9, 1.2}, w[5] = {0.5, 0.1, 0.1, 0.1, 0.1};
    const double ca[3] = {0.01, 0.01, 0.01}, al[3] = {0.1, 0.01, 0.001};   /* odd count: padded */
    ns_stage_cfg c;
    ns_stage s1, s2, s3;
    double *w1, *w2, *w3;                 /* exactly ns_stage_work_len: ASan sees any overrun */
    size_t wl;
    int i, k, a;
    unsigned seed = 12345u;
    memset(&c, 0, sizeof c);
    for (i = 0; i < NS1; ++i) bs[i] = 1;
    for (i = 0; i < NS2; ++i) bs[NS1 + i] = 2;
    bs[NS1 + NS2] = 3;
    for (i = 0; i < (int)(sizeof phi / sizeof phi[0]); ++i) phi[i] = 0.3 * sin(1.7 * i + 0.2);
    for (i = 0; i < 2 * NSTATES; ++i) {
        gamma[i] = cos(0.9 * i);
        cv[i] = sin(0.37 * i + 1.0);
        cp[i] = 1e-6 * cos(0.21 * i);
    }
    c.dt_s = 2.5e-5; c.oversample = 2; c.n_states = NSTATES; c.n_blocks = NS1 + NS2 + 1;
    c.block_size = bs; c.phi = phi; c.gamma = gamma; c.c_v = cv; c.c_p = cp;
    c.d_v[0] = 0.1; c.d_p[3] = 1e-8; c.delay_sub[0] = 3; c.delay_sub[1] = 1; c.drift_decim = 5;
    for (a = 0; a < 2; ++a) {
        ns_axis_cfg *ax = &c.axis[a];
        ax->dac_range_v = 10; ax->dac_lsb_v = 20.0 / 65536; ax->adc_range_v = 10; ax->adc_lsb_v = 20.0 / 65536;
        ax->amp_gain = a ? -20.0 : 20.0; ax->amp_bias_v = 40; ax->v_min = 0; ax->v_max = 100;
        ax->n_play = 5; ax->play_r = r; ax->play_w = w;
        ax->n_creep = 3; ax->creep_a = ca; ax->creep_alpha = al;
        ax->sensor_gain_m_per_v = 2.5e-6; ax->noise_sigma_v = 1e-3;
        ax->drift_rate_m_per_s = 1e-9; ax->drift_phi = 0.999; ax->drift_sigma_m = 1e-9; ax->drift_innov_m = 4e-11;
    }
    wl = ns_stage_work_len(&c);
    CHECK(wl > 0);
    w1 = malloc(wl * sizeof(double)); w2 = malloc(wl * sizeof(double)); w3 = malloc(wl * sizeof(double));
    if (!w1 || !w2 || !w3) return 1;
    CHECK(ns_stage_init(&s1, &c, w1, wl, 5, NS_FX_ALL) == NS_OK);
    CHECK(ns_stage_init(&s2, &c, w2, wl, 5, NS_FX_ALL) == NS_OK);
    CHECK(ns_stage_init(&s3, &c, w3, wl, 5, NS_FX_ALL) == NS_OK);
    s3.priv.avx = 0;                                   /* library, SSE2 build only */
    for (k = 0; k < 5000; ++k) {
        double v1[2], p1[2], v2[2], p2[2], v3[2], p3[2], q1[2], q2[2], q3[2], u[2];
        int t1[2], t2[2], t3[2];
        seed = seed * 1103515245u + 12345u;
        u[0] = 3.0 * sin(0.01 * k) + 1e-3 * (double)(seed >> 16) / 65536.0;
        u[1] = 2.5 * cos(0.013 * k);
        CHECK(ns_stage_sample(&s1, v1, p1) == NS_OK);          /* library: AVX build if the CPU has it */
        CHECK(ns_stage_sample_fast(&s2, v2, p2) == NS_OK);     /* this file: scalar */
        CHECK(ns_stage_sample(&s3, v3, p3) == NS_OK);          /* library: SSE2 only */
        CHECK(ns_stage_step(&s1, u, q1, t1) == NS_OK);
        ns_stage_step_fast(&s2, u, q2, t2);
        CHECK(ns_stage_step(&s3, u, q3, t3) == NS_OK);
        if (memcmp(v1, v3, sizeof v1) || memcmp(p1, p3, sizeof p1) || memcmp(s1.priv.out, s3.priv.out, sizeof s1.priv.out) ||
            memcmp(s1.priv.x, s3.priv.x, NSTATES * sizeof(double)) || memcmp(s1.priv.w, s3.priv.w, sizeof s1.priv.w)) {
            fprintf(stderr, "sample %d: AVX and SSE2 builds differ\n", k);
            CHECK(0);
            break;
        }
        /* compare the unquantized internals too: the ADC would hide last-bit differences */
        if (memcmp(v1, v2, sizeof v1) || memcmp(p1, p2, sizeof p1) || memcmp(q1, q2, sizeof q1) ||
            memcmp(s1.priv.out, s2.priv.out, sizeof s1.priv.out) || memcmp(s1.priv.x, s2.priv.x, NSTATES * sizeof(double)) ||
            memcmp(s1.priv.w, s2.priv.w, sizeof s1.priv.w) ||
            t1[0] != t2[0] || t1[1] != t2[1]) {
            fprintf(stderr, "sample %d: v %.17g/%.17g p %.17g/%.17g\n", k, v1[0], v2[0], p1[0], p2[0]);
            CHECK(0);
            break;
        }
    }
    free(w1); free(w2); free(w3);
    CHECK_DONE("test_simd");
}
