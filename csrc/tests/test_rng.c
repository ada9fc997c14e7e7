/* xoshiro256** and splitmix64 against their published reference outputs; ziggurat moments. */
#include <stdint.h>
#include "nanoscan/ns_rng.h"
#include "ns_check.h"

int main(void) {
    ns_rng rng;
    uint64_t sm = 0;
    size_t i;
    double s1 = 0, s2 = 0, s4 = 0, tail = 0;
    const size_t n = 2000000;

    /* splitmix64 from state 0 (reference implementation by S. Vigna) */
    CHECK(ns_splitmix64_next(&sm) == 0xE220A8397B1DCDAFULL);
    CHECK(ns_splitmix64_next(&sm) == 0x6E789E6AA1B965F4ULL);

    /* xoshiro256** from state {1, 2, 3, 4} (reference implementation) */
    CHECK(ns_rng_init(&rng, 0) == NS_OK);
    rng.s[0] = 1; rng.s[1] = 2; rng.s[2] = 3; rng.s[3] = 4;
    CHECK(ns_rng_next_u64(&rng) == 11520ULL);
    CHECK(ns_rng_next_u64(&rng) == 0ULL);
    CHECK(ns_rng_next_u64(&rng) == 1509978240ULL);
    CHECK(ns_rng_next_u64(&rng) == 1215971899390074240ULL);

    /* uniform strictly inside (0, 1) */
    ns_rng_reset(&rng, 42);
    for (i = 0; i < 100000; ++i) {
        double u = ns_rng_uniform(&rng);
        if (!(u > 0.0 && u < 1.0)) { CHECK(u > 0.0 && u < 1.0); break; }
    }

    /* ziggurat normals: mean 0, variance 1, kurtosis 3, tail mass beyond R = 3.4426 */
    ns_rng_reset(&rng, 7);
    for (i = 0; i < n; ++i) {
        double z = ns_rng_normal(&rng), z2 = z * z;
        s1 += z; s2 += z2; s4 += z2 * z2;
        tail += fabs(z) > 3.442619855899;
    }
    s1 /= (double)n; s2 /= (double)n; s4 /= (double)n; tail /= (double)n;
    CHECK_CLOSE(s1, 0.0, 5.0 / sqrt((double)n));
    CHECK_CLOSE(s2, 1.0, 5.0 * sqrt(2.0 / (double)n));
    CHECK_CLOSE(s4, 3.0, 5.0 * sqrt(96.0 / (double)n));
    CHECK_CLOSE(tail, 5.7628e-4, 5.0 * sqrt(5.76e-4 / (double)n));   /* 2 (1 - Phi(3.4426)) */

    /* same seed, same stream; reset reproduces */
    {
        ns_rng a, b;
        ns_rng_init(&a, 123);
        ns_rng_init(&b, 123);
        for (i = 0; i < 1000; ++i) CHECK(ns_rng_normal(&a) == ns_rng_normal(&b));
        ns_rng_reset(&a, 123);
        ns_rng_reset(&b, 124);
        CHECK(ns_rng_next_u64(&a) != ns_rng_next_u64(&b));
    }
    CHECK(ns_rng_init(NULL, 1) == NS_ERR_ARG);
    CHECK(ns_rng_fill_normal(&rng, NULL, 3) == NS_ERR_ARG);
    CHECK_DONE("test_rng");
}
