/* The lazy play-operator update of ns_stage (sorted thresholds) equals the plain recursion
 * y_j <- max(d - r_j, min(d + r_j, y_j)), h = sum_j w_j y_j, written out here, on inputs
 * with ramps, small reversals, repeated values and steps; unsorted thresholds run the
 * recursion itself. The stage is a pass-through (phi = 0, gamma = 1), so p = drive = h. */
#include <string.h>
#include "nanoscan/ns_stage.h"
#include "ns_check.h"

#define NP 10
#define WORK 256

static void axis(ns_axis_cfg *a, const double *r, const double *w) {
    memset(a, 0, sizeof *a);
    a->dac_range_v = 100.0; a->dac_lsb_v = 1e-3;
    a->amp_gain = 1.0; a->amp_bias_v = 0.0; a->v_min = -1000.0; a->v_max = 1000.0;
    a->sensor_gain_m_per_v = 1.0; a->adc_range_v = 100.0; a->adc_lsb_v = 1e-3; a->drift_phi = 1.0;
    a->n_play = NP; a->play_r = r; a->play_w = w;
}

/* Run n samples of input u[k] (both axes) and compare with the recursion; return the
 * largest |h - h_ref| / (1 + |h_ref|). */
static double run(const double *r, const double *w, int n, unsigned seed0) {
    ns_stage_cfg c;
    ns_stage st;
    static double work[WORK];
    double phi[1] = {0.0}, gamma[2] = {1.0, 0.0}, cv[2] = {1.0, 0.0}, cp[2] = {1.0, 0.0};
    double y[NP] = {0}, u = 0.0, worst = 0.0, v[2], p[2];
    int bs[1] = {1}, k, j;
    unsigned seed = seed0;
    memset(&c, 0, sizeof c);
    c.dt_s = 1e-3; c.oversample = 1; c.n_states = 1; c.n_blocks = 1; c.drift_decim = 1;
    c.block_size = bs; c.phi = phi; c.gamma = gamma; c.c_v = cv; c.c_p = cp;
    axis(&c.axis[0], r, w);
    axis(&c.axis[1], r, w);
    CHECK(ns_stage_work_len(&c) <= WORK);
    CHECK(ns_stage_init(&st, &c, work, WORK, 1, NS_FX_HYSTERESIS) == NS_OK);
    for (k = 0; k < n; ++k) {
        double in[2], h = 0.0;
        const int phase = (k / 500) % 4;
        seed = seed * 1103515245u + 12345u;
        if (phase == 0) u = 40.0 * sin(0.004 * k);                                    /* ramps */
        else if (phase == 1) u += 0.5 * ((double)(seed >> 16) / 65536.0 - 0.5);       /* jitter */
        else if (phase == 2) { if (k % 37 == 0) u = 60.0 * ((double)(seed >> 16) / 65536.0 - 0.5); }  /* steps, holds */
        else u = 30.0 * sin(0.02 * k) + 0.05 * ((double)(seed >> 16) / 65536.0);    /* ramps + noise */
        u = floor(u * 1e3 + 0.5) * 1e-3;                                               /* repeats */
        in[0] = u; in[1] = -0.5 * u;
        CHECK(ns_stage_sample(&st, v, p) == NS_OK);
        CHECK(ns_stage_step(&st, in, NULL, NULL) == NS_OK);
        for (j = 0; j < NP; ++j) {
            double lo = u - r[j], hi = u + r[j], yj = y[j];
            yj = yj > lo ? yj : lo;
            yj = yj < hi ? yj : hi;
            y[j] = yj;
            h += w[j] * yj;
        }
        {
            const double e = fabs(st.priv.w[0] - h) / (1.0 + fabs(h));
            if (e > worst) worst = e;
        }
    }
    return worst;
}

int main(void) {
    double r[NP], w[NP], ru[NP];
    int j;
    for (j = 0; j < NP; ++j) {
        r[j] = 2.5 * j;
        w[j] = j == 0 ? 0.9 : 0.02 + 0.001 * j;
    }
    CHECK(run(r, w, 40000, 7) < 1e-13);
    r[3] = r[2];                                      /* equal thresholds are sorted too */
    CHECK(run(r, w, 20000, 9) < 1e-13);
    r[0] = 0.5;                                       /* no elastic operator */
    CHECK(run(r, w, 20000, 11) < 1e-13);
    for (j = 0; j < NP; ++j) ru[j] = 2.5 * (NP - 1 - j);   /* unsorted: plain recursion */
    CHECK(run(ru, w, 20000, 13) < 1e-13);
    CHECK_DONE("test_hysteresis");
}
