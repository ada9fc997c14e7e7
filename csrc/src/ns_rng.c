#include <math.h>
#include <stddef.h>
#include "nanoscan/ns_rng.h"
#include "ns_rng_impl.h"

#define ZIG_R 3.442619855899              /* start of the tail, 128 layers */
#define ZIG_V 9.91256303526217e-3         /* area of each layer */

uint64_t ns_splitmix64_next(uint64_t *state) {
    uint64_t z = (*state += 0x9E3779B97F4A7C15ULL);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ULL;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBULL;
    return z ^ (z >> 31);
}

ns_status ns_rng_reset(ns_rng *rng, uint64_t seed) {
    uint64_t sm = seed;
    int i;
    if (!rng) return NS_ERR_ARG;
    for (i = 0; i < 4; ++i) rng->s[i] = ns_splitmix64_next(&sm);
    return NS_OK;
}

ns_status ns_rng_init(ns_rng *rng, uint64_t seed) {
    int i;
    double f;
    if (!rng) return NS_ERR_ARG;
    /* Ziggurat tables: x_0 = V / f(R) (base layer incl. tail), x_1 = R, x_128 = 0,
     * f(x_i) = f(x_{i-1}) + V / x_{i-1}  with f(x) = exp(-x^2/2). */
    f = exp(-0.5 * ZIG_R * ZIG_R);
    rng->zig_x[0] = ZIG_V / f;
    rng->zig_x[1] = ZIG_R;
    rng->zig_x[NS_RNG_ZIG_LAYERS] = 0.0;
    for (i = 2; i < NS_RNG_ZIG_LAYERS; ++i) {
        rng->zig_x[i] = sqrt(-2.0 * log(ZIG_V / rng->zig_x[i - 1] + f));
        f = exp(-0.5 * rng->zig_x[i] * rng->zig_x[i]);
    }
    for (i = 0; i < NS_RNG_ZIG_LAYERS; ++i) rng->zig_r[i] = rng->zig_x[i + 1] / rng->zig_x[i];
    return ns_rng_reset(rng, seed);
}

uint64_t ns_rng_next_u64(ns_rng *rng) { return ns_rng_next_fast(rng); }   /* xoshiro256**, ns_rng_impl.h */

double ns_rng_uniform(ns_rng *rng) {
    return ((double)(ns_rng_next_u64(rng) >> 11) + 0.5) * (1.0 / 9007199254740992.0);
}

/* Tail beyond x_min (Marsaglia 1964): x = -ln(U1)/x_min, accept if -2 ln(U2) >= x^2. */
static double normal_tail(ns_rng *rng, double x_min, int negative) {
    double x, y;
    do {
        x = log(ns_rng_uniform(rng)) / x_min;   /* <= 0 */
        y = log(ns_rng_uniform(rng));
    } while (-2.0 * y < x * x);
    return negative ? x - x_min : x_min - x;
}

/* The draw `bits` missed its layer's rectangle: finish it (wedge or tail), then redraw
 * until accepted. Same algorithm and draw order as a single loop over all paths. */
double ns_rng_normal_slow(ns_rng *rng, uint64_t bits) {
    for (;;) {
        const unsigned i = (unsigned)(bits & (NS_RNG_ZIG_LAYERS - 1));
        const double u = 2.0 * (((double)(bits >> 11) + 0.5) * (1.0 / 9007199254740992.0)) - 1.0;
        double x, f0, f1;
        if (fabs(u) < rng->zig_r[i]) return u * rng->zig_x[i];     /* inside the rectangle */
        if (i == 0) return normal_tail(rng, ZIG_R, u < 0.0);        /* base layer: the tail */
        x = u * rng->zig_x[i];                                      /* the wedge */
        f0 = exp(-0.5 * (rng->zig_x[i] * rng->zig_x[i] - x * x));
        f1 = exp(-0.5 * (rng->zig_x[i + 1] * rng->zig_x[i + 1] - x * x));
        if (f1 + ns_rng_uniform(rng) * (f0 - f1) < 1.0) return x;
        bits = ns_rng_next_u64(rng);
    }
}

double ns_rng_normal(ns_rng *rng) { return ns_rng_normal_fast(rng); }

ns_status ns_rng_fill_normal(ns_rng *rng, double *out, size_t n) {
    size_t k;
    if (!rng || (!out && n)) return NS_ERR_ARG;
    for (k = 0; k < n; ++k) out[k] = ns_rng_normal(rng);
    return NS_OK;
}
