/* ns_sim_run: the digital loop against a direct recursion, the computation delay, divergence. */
#include <math.h>
#include <string.h>
#include "nanoscan/ns_sim.h"
#include "ns_check.h"

#define N 200

static void axis(ns_axis_cfg *a) {
    memset(a, 0, sizeof *a);
    a->dac_range_v = 10.0; a->dac_lsb_v = 1e-3;
    a->amp_gain = 1.0; a->v_min = -1e3; a->v_max = 1e3;
    a->sensor_gain_m_per_v = 1.0; a->adc_range_v = 10.0; a->adc_lsb_v = 1e-3;
    a->drift_phi = 1.0;
}

int main(void) {
    /* Plant per axis: x[k+1] = a x[k] + (1 - a) u[k], v = x (two 1x1 blocks, no delay). */
    const double a = 0.7, kp = 0.5;
    const int bs[2] = {1, 1};
    const double phi[2] = {0.7, 0.7}, gamma[4] = {0.3, 0.0, 0.0, 0.3};
    const double cv[4] = {1, 0, 0, 1}, cp[4] = {1, 0, 0, 1};
    ns_stage_cfg c;
    ns_stage st;
    ns_ss kx, ky;
    ns_loop loop;
    ns_sim_stats stats;
    const double Dk[1] = {kp}, Dneg[1] = {-3.0};
    static double work[256], r[2 * N], pos[2 * N], mv[2 * N], ud[2 * N];
    int k, delay;

    memset(&c, 0, sizeof c);
    c.dt_s = 1e-3; c.oversample = 1; c.n_states = 2; c.n_blocks = 2;
    c.block_size = bs; c.phi = phi; c.gamma = gamma; c.c_v = cv; c.c_p = cp;
    c.drift_decim = 1;
    axis(&c.axis[0]); axis(&c.axis[1]);
    for (k = 0; k < N; ++k) { r[2 * k] = 1.0; r[2 * k + 1] = -0.5; }

    for (delay = 0; delay <= 1; ++delay) {
        double x = 0.0, pend = 0.0;
        CHECK(ns_stage_init(&st, &c, work, 256, 1, delay ? NS_FX_DELAY : 0) == NS_OK);
        CHECK(ns_ss_init(&kx, 0, 1, 1, NULL, NULL, NULL, Dk, NULL, NULL) == NS_OK);
        CHECK(ns_ss_init(&ky, 0, 1, 1, NULL, NULL, NULL, Dk, NULL, NULL) == NS_OK);
        memset(&loop, 0, sizeof loop);
        loop.kx = &kx; loop.ky = &ky; loop.delay = delay;
        CHECK(ns_sim_run(&st, &loop, r, NULL, N, pos, mv, ud, &stats) == NS_OK);
        CHECK(stats.fail_index == N && stats.saturated[0] == 0);
        for (k = 0; k < N; ++k) {       /* the same loop, written out */
            const double v = x, u = kp * (1.0 - v), applied = delay ? pend : u;
            CHECK_CLOSE(mv[2 * k], v, 1e-14);
            CHECK_CLOSE(ud[2 * k], applied, 1e-14);
            x = a * x + (1 - a) * applied;
            pend = u;
        }
        /* static error of a proportional loop: r kp / (1 + kp) */
        CHECK_CLOSE(mv[2 * (N - 1)], kp / (1 + kp), 1e-12);
        CHECK_CLOSE(mv[2 * (N - 1) + 1], -0.5 * kp / (1 + kp), 1e-12);
    }

    /* open loop feed-forward: u = uff */
    CHECK(ns_stage_init(&st, &c, work, 256, 1, 0) == NS_OK);
    CHECK(ns_sim_run(&st, NULL, NULL, r, N, pos, mv, ud, &stats) == NS_OK);
    CHECK_CLOSE(pos[2 * (N - 1)], 1.0, 1e-12);
    CHECK_CLOSE(pos[2 * (N - 1) + 1], -0.5, 1e-12);

    /* positive feedback without saturation diverges; the failing sample is reported */
    CHECK(ns_stage_init(&st, &c, work, 256, 1, 0) == NS_OK);
    ns_ss_init(&kx, 0, 1, 1, NULL, NULL, NULL, Dneg, NULL, NULL);
    ns_ss_init(&ky, 0, 1, 1, NULL, NULL, NULL, Dneg, NULL, NULL);
    memset(&loop, 0, sizeof loop);
    loop.kx = &kx; loop.ky = &ky;
    {
        static double big_r[2 * 4000], bp[2 * 4000], bm[2 * 4000], bu[2 * 4000];
        for (k = 0; k < 2 * 4000; ++k) big_r[k] = 1.0;
        CHECK(ns_sim_run(&st, &loop, big_r, NULL, 4000, bp, bm, bu, &stats) == NS_ERR_NONFINITE);
        CHECK(stats.fail_index > 10 && stats.fail_index < 4000);
        CHECK(isfinite(bm[2 * (stats.fail_index - 1)]));
    }
    /* with saturation on, the same loop stays bounded and counts the clipped samples */
    CHECK(ns_stage_init(&st, &c, work, 256, 1, NS_FX_SATURATION) == NS_OK);
    CHECK(ns_sim_run(&st, &loop, r, NULL, N, pos, mv, ud, &stats) == NS_OK);
    CHECK(stats.saturated[0] > N / 2);
    CHECK(stats.diverged_axis == -1 && stats.diverged_cause == NS_DIVERGED_NONE);   /* unsupervised */

    /* supervised: it stops at the end of the first block of `hold` samples in which x was
     * clipped for at least half of them (found in the unsupervised run above: the DAC clips at
     * its 10 V range) */
    {
        const long hold = 25;
        long count = 0;
        size_t want = N;
        for (k = 0; k < N && want == N; ++k) {
            count += ud[2 * k] == 10.0 || ud[2 * k] == -10.0;
            if ((k + 1) % hold == 0) {
                if (2 * count >= hold) want = (size_t)k;
                count = 0;
            }
        }
        CHECK(want < N);
        CHECK(ns_stage_init(&st, &c, work, 256, 1, NS_FX_SATURATION) == NS_OK);
        loop.diverge_hold = hold;
        CHECK(ns_sim_run(&st, &loop, r, NULL, N, pos, mv, ud, &stats) == NS_DIVERGED);
        CHECK(stats.fail_index == want && stats.diverged_axis == 0 && stats.diverged_cause == NS_DIVERGED_SATURATED);
    }
    /* supervised by the error envelope: without saturation the same loop runs away; it stops
     * at the end of the first block where |e_x| = |1 - v_x| was above 2 V for half of it */
    {
        const long hold = 5;
        long count = 0;
        size_t want = N;
        CHECK(ns_stage_init(&st, &c, work, 256, 1, 0) == NS_OK);
        loop.diverge_hold = 0;
        CHECK(ns_sim_run(&st, &loop, r, NULL, N, pos, mv, ud, &stats) == NS_OK);   /* grows, finite over N */
        CHECK(fabs(mv[2 * (N - 1)]) > 1e6);
        for (k = 0; k < N && want == N; ++k) {
            count += fabs(1.0 - mv[2 * k]) > 2.0;
            if ((k + 1) % hold == 0) {
                if (2 * count >= hold) want = (size_t)k;
                count = 0;
            }
        }
        CHECK(want < N);
        CHECK(ns_stage_init(&st, &c, work, 256, 1, 0) == NS_OK);
        loop.diverge_hold = hold;
        loop.diverge_err_v[0] = 2.0;
        loop.diverge_err_v[1] = 1e300;
        CHECK(ns_sim_run(&st, &loop, r, NULL, N, pos, mv, ud, &stats) == NS_DIVERGED);
        CHECK(stats.fail_index == want && stats.diverged_axis == 0 && stats.diverged_cause == NS_DIVERGED_ENVELOPE);
    }

    /* bad loops are rejected */
    memset(&loop, 0, sizeof loop);
    loop.kx = &kx;                                    /* kx without ky */
    CHECK(ns_sim_run(&st, &loop, r, NULL, N, pos, mv, ud, &stats) == NS_ERR_ARG);
    CHECK(ns_sim_run(&st, NULL, r, NULL, N, NULL, mv, ud, &stats) == NS_ERR_ARG);
    CHECK_DONE("test_sim");
}
