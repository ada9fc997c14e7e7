/* ns_stage on hand-made stages whose responses are known in closed form. */
#include <string.h>
#include "nanoscan/ns_stage.h"
#include "ns_check.h"

#define WORK 256

/* A linear, effect-free axis: unity amplifier, wide limits, fine converters. */
static void plain_axis(ns_axis_cfg *a) {
    memset(a, 0, sizeof *a);
    a->dac_range_v = 10.0; a->dac_lsb_v = 1e-3;
    a->amp_gain = 1.0; a->amp_bias_v = 0.0; a->v_min = -100.0; a->v_max = 100.0;
    a->sensor_gain_m_per_v = 1.0;
    a->adc_range_v = 10.0; a->adc_lsb_v = 1e-3;
    a->drift_phi = 1.0;
}

/* Stage: one 1x1 block x' = phi x + (1 - phi) w_x seen by v_x and p_x; y output unused. */
static void lag_stage(ns_stage_cfg *c, double *phi, double *gamma, double *cv, double *cp, int *bs, double a, int delay) {
    memset(c, 0, sizeof *c);
    c->dt_s = 1e-3; c->oversample = 1; c->n_states = 1; c->n_blocks = 1;
    bs[0] = 1; phi[0] = a; gamma[0] = 1.0 - a; gamma[1] = 0.0;
    cv[0] = 1.0; cv[1] = 0.0; cp[0] = 1.0; cp[1] = 0.0;
    c->block_size = bs; c->phi = phi; c->gamma = gamma; c->c_v = cv; c->c_p = cp;
    c->delay_sub[0] = delay; c->delay_sub[1] = 0; c->drift_decim = 1;
    plain_axis(&c->axis[0]); plain_axis(&c->axis[1]);
}

int main(void) {
    ns_stage_cfg c;
    ns_stage st;
    double work[WORK], phi[4], gamma[8], cv[4], cp[4], v[2], p[2], q[2];
    int bs[2], sat[2], k;
    const double u1[2] = {1.0, 0.0}, u0[2] = {0.0, 0.0};

    /* 1. linear lag with a 2-sample sensor delay: v[k] = 1 - a^(k-2), p[k] = 1 - a^k */
    lag_stage(&c, phi, gamma, cv, cp, bs, 0.8, 2);
    CHECK(ns_stage_work_len(&c) > 0 && ns_stage_work_len(&c) <= WORK);
    CHECK(ns_stage_init(&st, &c, work, WORK, 1, 0) == NS_OK);
    for (k = 0; k < 40; ++k) {
        CHECK(ns_stage_sample(&st, v, p) == NS_OK);
        CHECK_CLOSE(p[0], 1.0 - pow(0.8, k), 1e-14);
        CHECK_CLOSE(v[0], k < 2 ? 0.0 : 1.0 - pow(0.8, k - 2), 1e-14);
        CHECK(ns_stage_step(&st, u1, q, sat) == NS_OK);
        CHECK(q[0] == 1.0 && sat[0] == 0);
    }
    /* reset returns to rest */
    CHECK(ns_stage_reset(&st, 1) == NS_OK);
    CHECK(ns_stage_sample(&st, v, p) == NS_OK && p[0] == 0.0 && v[0] == 0.0);

    /* 2. oversampling by 2 with the half-period coefficients gives the same samples */
    {
        ns_stage st2;
        double w2[WORK], phi2[1], g2[2], cv2[2], cp2[2], v2[2], p2[2];
        int bs2[1];
        ns_stage_cfg c2;
        lag_stage(&c2, phi2, g2, cv2, cp2, bs2, sqrt(0.8), 4);
        c2.oversample = 2;
        lag_stage(&c, phi, gamma, cv, cp, bs, 0.8, 2);
        CHECK(ns_stage_init(&st, &c, work, WORK, 1, 0) == NS_OK);
        CHECK(ns_stage_init(&st2, &c2, w2, WORK, 1, 0) == NS_OK);
        for (k = 0; k < 30; ++k) {
            const double uk[2] = {sin(0.3 * k), 0.0};
            ns_stage_sample(&st, v, p);
            ns_stage_sample(&st2, v2, p2);
            CHECK_CLOSE(v[0], v2[0], 1e-13);
            CHECK_CLOSE(p[0], p2[0], 1e-13);
            ns_stage_step(&st, uk, NULL, NULL);
            ns_stage_step(&st2, uk, NULL, NULL);
        }
    }

    /* 3. DAC/ADC quantization and saturation (amplifier 10 V/V into +-5 V) */
    lag_stage(&c, phi, gamma, cv, cp, bs, 0.0, 0);          /* phi = 0: x[k+1] = w[k] */
    c.axis[0].dac_lsb_v = 0.01; c.axis[0].adc_lsb_v = 0.01;
    CHECK(ns_stage_init(&st, &c, work, WORK, 1, NS_FX_QUANTIZATION) == NS_OK);
    ns_stage_sample(&st, v, p);
    { const double u[2] = {0.123456, 0.0}; ns_stage_step(&st, u, q, sat); }
    CHECK_CLOSE(q[0], 0.12, 1e-15);
    CHECK(sat[0] == 0);
    ns_stage_sample(&st, v, p);
    CHECK_CLOSE(p[0], 0.12, 1e-15);
    CHECK_CLOSE(v[0], 0.12, 1e-15);
    c.axis[0].amp_gain = 10.0; c.axis[0].v_min = -5.0; c.axis[0].v_max = 5.0;
    CHECK(ns_stage_init(&st, &c, work, WORK, 1, NS_FX_SATURATION) == NS_OK);
    ns_stage_sample(&st, v, p);
    ns_stage_step(&st, u1, q, sat);                          /* 10 V asked, 5 V allowed */
    CHECK(sat[0] == 1 && sat[1] == 0);
    ns_stage_sample(&st, v, p);
    CHECK_CLOSE(p[0], 0.5, 1e-15);                           /* drive = 5 V / 10 */
    { const double u[2] = {20.0, 0.0}; ns_stage_step(&st, u, q, sat); }
    CHECK(q[0] == 10.0 && sat[0] == 1);                      /* DAC range clip */

    /* 4. one play operator of threshold 1 V: 0 -> 3 -> 0 V gives 2 then 1 */
    {
        const double r[1] = {1.0}, wgt[1] = {1.0};
        lag_stage(&c, phi, gamma, cv, cp, bs, 0.0, 0);
        c.axis[0].n_play = 1; c.axis[0].play_r = r; c.axis[0].play_w = wgt;
        CHECK(ns_stage_init(&st, &c, work, WORK, 1, NS_FX_HYSTERESIS) == NS_OK);
        ns_stage_sample(&st, v, p);
        { const double u[2] = {3.0, 0.0}; ns_stage_step(&st, u, NULL, NULL); }
        ns_stage_sample(&st, v, p);
        CHECK_CLOSE(p[0], 2.0, 1e-15);
        ns_stage_step(&st, u0, NULL, NULL);
        ns_stage_sample(&st, v, p);
        CHECK_CLOSE(p[0], 1.0, 1e-15);
    }

    /* 5. one creep relaxation: w[k] = 1 + a (1 - (1 - alpha)^(k+1)) for a unit step */
    {
        const double ca[1] = {0.05}, al[1] = {0.1};
        lag_stage(&c, phi, gamma, cv, cp, bs, 0.0, 0);
        c.axis[0].n_creep = 1; c.axis[0].creep_a = ca; c.axis[0].creep_alpha = al;
        CHECK(ns_stage_init(&st, &c, work, WORK, 1, NS_FX_CREEP) == NS_OK);
        ns_stage_sample(&st, v, p);
        for (k = 0; k < 30; ++k) {
            ns_stage_step(&st, u1, NULL, NULL);
            ns_stage_sample(&st, v, p);
            CHECK_CLOSE(p[0], 1.0 + 0.05 * (1.0 - pow(0.9, k + 1)), 1e-14);
        }
    }

    /* 6. sensor noise: zero mean, the given sigma, seeded; drift: the linear rate */
    {
        const int n = 100000;
        double s1 = 0, s2 = 0, first = 0;
        lag_stage(&c, phi, gamma, cv, cp, bs, 0.5, 0);
        c.axis[0].noise_sigma_v = 0.01;
        CHECK(ns_stage_init(&st, &c, work, WORK, 99, NS_FX_NOISE) == NS_OK);
        for (k = 0; k < n; ++k) {
            ns_stage_sample(&st, v, p);
            if (k == 0) first = v[0];
            s1 += v[0]; s2 += v[0] * v[0];
            CHECK(p[0] == 0.0);
            ns_stage_step(&st, u0, NULL, NULL);
        }
        CHECK_CLOSE(s1 / n, 0.0, 5 * 0.01 / sqrt((double)n));
        CHECK_CLOSE(sqrt(s2 / n), 0.01, 0.01 * 5 * sqrt(0.5 / n));
        ns_stage_reset(&st, 99);
        ns_stage_sample(&st, v, p);
        CHECK(v[0] == first);
        ns_stage_step(&st, u0, NULL, NULL);

        c.axis[0].noise_sigma_v = 0.0;
        c.axis[0].drift_rate_m_per_s = 2e-9;
        CHECK(ns_stage_init(&st, &c, work, WORK, 1, NS_FX_DRIFT) == NS_OK);
        for (k = 0; k < 100; ++k) {
            ns_stage_sample(&st, v, p);
            CHECK_CLOSE(p[0], 2e-9 * k * 1e-3, 1e-24);
            CHECK_CLOSE(v[0], p[0], 1e-24);
            ns_stage_step(&st, u0, NULL, NULL);
        }
    }

    /* 7. misuse is a status code */
    lag_stage(&c, phi, gamma, cv, cp, bs, 0.5, 0);
    CHECK(ns_stage_init(&st, &c, work, 1, 1, 0) == NS_ERR_CAPACITY);
    CHECK(ns_stage_init(&st, &c, work, WORK, 1, 0) == NS_OK);
    CHECK(ns_stage_step(&st, u1, q, sat) == NS_ERR_ARG);                /* step before sample */
    CHECK(ns_stage_sample(&st, v, p) == NS_OK);
    CHECK(ns_stage_sample(&st, v, p) == NS_ERR_ARG);                    /* sample twice */
    { const double bad[2] = {NAN, 0.0}; CHECK(ns_stage_step(&st, bad, q, sat) == NS_ERR_NONFINITE); }
    CHECK(ns_stage_step(&st, NULL, q, sat) == NS_ERR_ARG);
    c.oversample = 0;
    CHECK(ns_stage_check(&c) == NS_ERR_ARG && ns_stage_work_len(&c) == 0);
    c.oversample = 1;
    phi[0] = INFINITY;
    CHECK(ns_stage_check(&c) == NS_ERR_ARG);
    phi[0] = 0.5;
    c.delay_sub[0] = -1;
    CHECK(ns_stage_check(&c) == NS_ERR_ARG);
    c.delay_sub[0] = 0;
    c.axis[1].v_min = 200.0;                                               /* v_min >= v_max */
    CHECK(ns_stage_check(&c) == NS_ERR_ARG);
    c.axis[1].v_min = -100.0;
    {
        int bs2[2] = {2, 1};                                               /* not sorted by size */
        c.n_states = 3; c.n_blocks = 2; c.block_size = bs2;
        CHECK(ns_stage_check(&c) == NS_ERR_ARG);
    }
    CHECK(ns_stage_check(NULL) == NS_ERR_ARG);
    CHECK_DONE("test_stage");
}
