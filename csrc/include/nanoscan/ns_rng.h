/* nanoscan: seeded pseudo-random numbers (uniform and Gaussian).
 *
 * Algorithms (all documented, all reproducible bit for bit on any C99 platform):
 *   - state seeding: splitmix64 (Steele, Lea, Flood 2014), x <- x + 0x9E3779B97F4A7C15,
 *       z = x; z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9; z = (z ^ (z >> 27)) * 0x94D049BB133111EB;
 *       out = z ^ (z >> 31); four outputs fill the xoshiro state.
 *   - generator: xoshiro256** 1.0 (Blackman, Vigna 2018),
 *       out = rotl(s1 * 5, 7) * 9; t = s1 << 17; s2 ^= s0; s3 ^= s1; s1 ^= s2; s0 ^= s3;
 *       s2 ^= t; s3 = rotl(s3, 45).
 *   - uniform: u = (out >> 11 + 0.5) * 2^-53, in the open interval (0, 1).
 *   - standard normal: the ziggurat of Marsaglia & Tsang (2000) with 128 layers in the
 *       form of Doornik (2005, "An improved ziggurat method to generate normal random
 *       samples"): one 64-bit draw gives the layer (low 7 bits) and an independent
 *       uniform (top 53 bits); the base layer samples the tail beyond R = 3.442619855899
 *       by Marsaglia's exponential rejection. About 99 % of draws take the fast path.
 *
 * Caller-owned: the ns_rng struct holds the state and the ziggurat tables
 * (257 doubles); ns_rng_init fills both. No allocation, no global state.
 */
#ifndef NANOSCAN_NS_RNG_H
#define NANOSCAN_NS_RNG_H

#include <stddef.h>
#include <stdint.h>
#include "nanoscan/ns_common.h"

#ifdef __cplusplus
extern "C" {
#endif

#define NS_RNG_ZIG_LAYERS 128

typedef struct {
    uint64_t s[4];                            /* xoshiro256** state */
    double zig_x[NS_RNG_ZIG_LAYERS + 1];      /* layer edges x_i */
    double zig_r[NS_RNG_ZIG_LAYERS];          /* x_{i+1} / x_i */
} ns_rng;

/* Advance a splitmix64 state and return its next output. */
uint64_t ns_splitmix64_next(uint64_t *state);

/* Seed the generator from a 64-bit seed (splitmix64) and build the ziggurat tables. */
ns_status ns_rng_init(ns_rng *rng, uint64_t seed);

/* Re-seed without rebuilding the tables (ns_rng_init must have been called once). */
ns_status ns_rng_reset(ns_rng *rng, uint64_t seed);

/* Return the next raw 64-bit output of xoshiro256**. */
uint64_t ns_rng_next_u64(ns_rng *rng);

/* Return a uniform double in the open interval (0, 1). */
double ns_rng_uniform(ns_rng *rng);

/* Return a standard normal deviate (ziggurat). */
double ns_rng_normal(ns_rng *rng);

/* Fill out[0..n-1] with standard normal deviates. */
ns_status ns_rng_fill_normal(ns_rng *rng, double *out, size_t n);

#ifdef __cplusplus
}
#endif
#endif
