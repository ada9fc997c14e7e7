/* Internal: the one place where the core's SIMD builds are decided.
 *
 * Include it FIRST in every source file of the core (before any header that defines a
 * function): the compiler settings below apply to the functions defined after them, and GCC
 * inlines only between functions compiled with the same settings.
 *
 * Builds. Every kernel of the step paths has a scalar version, named ..._scalar: the
 * reference, whose order of operations and of additions every SIMD version keeps, so that
 * all versions give the same bits (csrc/tests/test_simd.c, test_sim_avx.c). Where SSE2 is
 * available (the x86-64 baseline) a ..._sse2 version does the x and y axes (or two blocks)
 * in the two lanes of one register. A few kernels also have an ..._avx version (four lanes);
 * those exist only in the AVX translation unit, ns_avx.c, which compiles the whole of
 * ns_sim_run and ns_stage_step for AVX (the SSE2 code there in 3-operand VEX form; no FMA:
 * AVX alone does not contract, so the bits stay those of the scalar path).
 *
 *   NS_SIMD_SSE2        1: the ..._sse2 kernels are compiled (SSE2, NS_NO_SIMD not defined)
 *   NS_SIMD_AVX_BUILD   1: ns_avx.c is an AVX build (GCC on x86-64 with SSE2, neither
 *                       NS_NO_SIMD nor NS_NO_AVX defined); 0: it is a second copy of the
 *                       SSE2/scalar build, never chosen
 *   NS_SIMD_AVX         1 inside ns_avx.c when it is the AVX build (it defines NS_SIMD_AVX_TU)
 *   NS_SIMD_PICK(f)     the version of kernel f for this translation unit: f##_avx, f##_sse2
 *                       or f##_scalar (kernels with all three versions)
 *   NS_SIMD_PICK2(f)    f##_sse2 or f##_scalar (kernels without an AVX version)
 *
 * Dispatch: ns_stage_init sets the stage's private flag avx from ns_simd_cpu_avx(); the two
 * entry points with an AVX build (ns_sim_run in ns_sim.c, ns_stage_step in ns_stage.c)
 * check ns_simd_use_avx(st) once per call and hand the whole call to ns_sim_run_avx or
 * ns_stage_step_avx (ns_avx.c). Inside a build, kernels are chosen at compile time; ns_avx.c
 * calls nothing in ns_sim.c or ns_stage.c.
 */
#ifndef NANOSCAN_NS_SIMD_H
#define NANOSCAN_NS_SIMD_H

/* GCC's -O3 vectorizers pack the short fixed-shape recursions of the step paths into
 * shuffles and spills that cost more than they save (yong2009 stage, measured: 56 -> 37 ns
 * per sample without them); the step paths are therefore compiled without them. */
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC optimize("no-tree-vectorize")
#endif

#if defined(__SSE2__) && !defined(NS_NO_SIMD)
#define NS_SIMD_SSE2 1
#else
#define NS_SIMD_SSE2 0
#endif

#if NS_SIMD_SSE2 && defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && !defined(NS_NO_AVX)
#define NS_SIMD_AVX_BUILD 1
#else
#define NS_SIMD_AVX_BUILD 0
#endif

#if NS_SIMD_AVX_BUILD && defined(NS_SIMD_AVX_TU)
#pragma GCC target("avx")
#define NS_SIMD_AVX 1
#else
#define NS_SIMD_AVX 0
#endif

#if NS_SIMD_AVX
#include <immintrin.h>
#elif NS_SIMD_SSE2
#include <emmintrin.h>
#endif
#if NS_SIMD_SSE2
#include <xmmintrin.h>
#endif

#if NS_SIMD_AVX
#define NS_SIMD_PICK(f) f##_avx
#elif NS_SIMD_SSE2
#define NS_SIMD_PICK(f) f##_sse2
#else
#define NS_SIMD_PICK(f) f##_scalar
#endif
#if NS_SIMD_SSE2
#define NS_SIMD_PICK2(f) f##_sse2
#else
#define NS_SIMD_PICK2(f) f##_scalar
#endif

/* The AVX build inlines the whole sample into the loop (one function, no calls). */
#if NS_SIMD_AVX
#define NS_SIMD_INLINE static inline __attribute__((always_inline))
#else
#define NS_SIMD_INLINE static inline
#endif

/* Internal symbols of the core: called directly, not through the PLT of the extension. */
#if defined(__GNUC__)
#define NS_SIMD_HIDDEN __attribute__((visibility("hidden")))
#else
#define NS_SIMD_HIDDEN
#endif

#include <stddef.h>
#include "nanoscan/ns_sim.h"
#include "nanoscan/ns_stage.h"

/* 1 when the CPU can run the AVX build (0 where there is none). */
static inline int ns_simd_cpu_avx(void) {
#if NS_SIMD_AVX_BUILD
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx") ? 1 : 0;
#else
    return 0;
#endif
}

/* 1 when a call on st goes to the AVX build. */
static inline int ns_simd_use_avx(const ns_stage *st) { return NS_SIMD_AVX_BUILD && st && st->priv.avx; }

/* The AVX builds of the entry points (ns_avx.c); arguments already checked by the callers. */
NS_SIMD_HIDDEN ns_status ns_sim_run_avx(ns_stage *st, const ns_loop *loop, const double *r, const double *uff, size_t n,
                                        double *pos, double *meas_v, double *u_dac, ns_sim_stats *stats);
NS_SIMD_HIDDEN void ns_stage_step_avx(ns_stage *st, const double *u, double *q, int *sat);

/* Subnormals flushed to zero over a run (FTZ | DAZ; ns_sim_run): decaying states of a quiet
 * stage pass through subnormal numbers, which cost ~100 cycles per operation on x86; values
 * below 2.2e-308 are nothing here (positions are ~1e-9 m, volts ~1e-4). */
static inline unsigned ns_simd_ftz_begin(void) {
#if NS_SIMD_SSE2
    const unsigned csr = _mm_getcsr();
    _mm_setcsr(csr | 0x8040u);
    return csr;
#else
    return 0u;
#endif
}

static inline void ns_simd_ftz_end(unsigned csr) {
#if NS_SIMD_SSE2
    _mm_setcsr(csr);
#else
    (void)csr;
#endif
}

#endif
