/* Dense / Hessenberg ns_ss and modal ns_modal against closed-form recursions. */
#include "nanoscan/ns_modal.h"
#include "nanoscan/ns_ss.h"
#include "ns_check.h"

int main(void) {
    /* First-order lag y[k] = x[k], x[k+1] = a x[k] + (1 - a) u: unit-step response 1 - a^k. */
    {
        const double a = 0.9, A[1] = {0.9}, B[1] = {0.1}, C[1] = {1.0}, D[1] = {0.0};
        double x[1], w[1], y, u = 1.0;
        ns_ss ss;
        int k;
        CHECK(ns_ss_init(&ss, 1, 1, 1, A, B, C, D, x, w) == NS_OK);
        for (k = 0; k < 50; ++k) {
            ns_ss_step(&ss, &u, &y);
            CHECK_CLOSE(y, 1.0 - pow(a, k), 1e-14);
        }
        CHECK(ns_ss_reset(&ss) == NS_OK && ss.x[0] == 0.0);
    }
    /* Hessenberg kernel = dense kernel on an upper Hessenberg A (2 inputs, 2 outputs). */
    {
        const double A[16] = {0.5, 0.1, -0.2, 0.05, 0.3, 0.6, 0.1, 0.0, 0.0, -0.2, 0.7, 0.1, 0.0, 0.0, 0.15, 0.4};
        const double B[8] = {1, 0, 0, 1, 0.5, 0.5, -1, 0.2};
        const double C[8] = {1, 2, 3, 4, -1, 0.5, 0, 2};
        const double D[4] = {0.1, 0, 0, -0.2};
        double x1[4], w1[4], x2[4], w2[4], y1[2], y2[2], u[2];
        ns_ss d, h;
        int k;
        CHECK(ns_ss_init(&d, 4, 2, 2, A, B, C, D, x1, w1) == NS_OK);
        CHECK(ns_ss_init_hessenberg(&h, 4, 2, 2, A, B, C, D, x2, w2) == NS_OK);
        for (k = 0; k < 200; ++k) {
            u[0] = sin(0.1 * k); u[1] = (k % 7) - 3.0;
            ns_ss_step(&d, u, y1);
            ns_ss_step(&h, u, y2);
            CHECK_CLOSE(y1[0], y2[0], 1e-12 * (1 + fabs(y1[0])));
            CHECK_CLOSE(y1[1], y2[1], 1e-12 * (1 + fabs(y1[1])));
        }
    }
    /* Modal form: a real pole and a rotation block equal the same dense system. */
    {
        const double r = 0.95, th = 0.3, s = 0.9 * sin(th), c = 0.9 * cos(th);
        const double coef[3 + 8] = {r, 1.0, 0.5, c, s, -s, c, 1.0, 0.0, 0.2, -0.7};
        const double A[9] = {r, 0, 0, 0, c, s, 0, -s, c}, B[3] = {1.0, 1.0, 0.0}, C[3] = {0.5, 0.2, -0.7};
        const double D[1] = {0.3};
        double xm[3], xd[3], wd[3], y1, y2;
        ns_modal m;
        ns_ss d;
        int k;
        CHECK(ns_modal_init(&m, 1, 1, coef, 0.3, xm) == NS_OK);
        CHECK(ns_ss_init(&d, 3, 1, 1, A, B, C, D, xd, wd) == NS_OK);
        for (k = 0; k < 300; ++k) {
            double e = cos(0.05 * k) + (k == 3);
            y1 = ns_modal_step(&m, e);
            ns_ss_step(&d, &e, &y2);
            CHECK_CLOSE(y1, y2, 1e-13);
        }
    }
    /* Bad arguments are status codes, not crashes. */
    {
        double x[1], w[1];
        const double one[1] = {1.0};
        ns_ss ss;
        ns_modal m;
        CHECK(ns_ss_init(NULL, 1, 1, 1, one, one, one, one, x, w) == NS_ERR_ARG);
        CHECK(ns_ss_init(&ss, -1, 1, 1, one, one, one, one, x, w) == NS_ERR_ARG);
        CHECK(ns_ss_init(&ss, 1, 0, 1, one, one, one, one, x, w) == NS_ERR_ARG);
        CHECK(ns_ss_init(&ss, 1, 1, NS_SS_MAX_IO + 1, one, one, one, one, x, w) == NS_ERR_ARG);
        CHECK(ns_ss_init(&ss, 1, 1, 1, NULL, one, one, one, x, w) == NS_ERR_ARG);
        CHECK(ns_ss_init(&ss, 0, 1, 1, NULL, NULL, NULL, one, NULL, NULL) == NS_OK);   /* static gain */
        CHECK(ns_modal_init(&m, -1, 0, one, 0.0, x) == NS_ERR_ARG);
        CHECK(ns_modal_init(&m, 1, 0, NULL, 0.0, x) == NS_ERR_ARG);
    }
    CHECK_DONE("test_ss");
}
