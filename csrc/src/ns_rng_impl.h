/* Internal: inlined xoshiro256** step and the ziggurat's fast path (see ns_rng.h). */
#ifndef NANOSCAN_NS_RNG_IMPL_H
#define NANOSCAN_NS_RNG_IMPL_H

#include <math.h>
#include "nanoscan/ns_rng.h"

/* The slow path of ns_rng_normal (wedges and tail), in ns_rng.c. */
double ns_rng_normal_slow(ns_rng *rng, uint64_t bits);

static inline uint64_t ns_rng_next_fast(ns_rng *rng) {
    uint64_t *s = rng->s;
    const uint64_t out = ((s[1] * 5) << 7 | (s[1] * 5) >> 57) * 9;
    const uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = (s[3] << 45) | (s[3] >> 19);
    return out;
}

/* Standard normal: the rectangle test of the ziggurat inline (about 99 % of draws). */
static inline double ns_rng_normal_fast(ns_rng *rng) {
    const uint64_t bits = ns_rng_next_fast(rng);
    const unsigned i = (unsigned)(bits & (NS_RNG_ZIG_LAYERS - 1));
    const double u = 2.0 * (((double)(bits >> 11) + 0.5) * (1.0 / 9007199254740992.0)) - 1.0;
    if (fabs(u) < rng->zig_r[i]) return u * rng->zig_x[i];
    return ns_rng_normal_slow(rng, bits);
}

#endif
