/* nanoscan: the simulated XY stage as a step-wise object (DAC in, ADC out).
 *
 * One controller sample k (period T = dt_s) is two calls, in this order:
 *     ns_stage_sample(st, v_adc, pos_m);   ADC reading v[k] and true position p[k] at t = kT
 *     ns_stage_step(st, u, u_dac, sat);    DAC value u held over [kT, (k+1)T), advance to k+1
 * (calling them out of order returns NS_ERR_ARG). A real-time loop reads with _sample,
 * computes, writes with _step; ns_sim_run (ns_sim.h) does exactly that.
 *
 * Per axis a (0 = x, 1 = y), in ns_stage_step (flags select the effects, NS_FX_*):
 *   DAC          q   = u rounded to lsb (ties to even), then within the codes [-R, R - lsb]
 *                                                                  (QUANTIZATION; R = dac_range_v)
 *                q   = clip(u, -R, R)                              (SATURATION without QUANTIZATION)
 *   amplifier    V   = bias + gain*q, clipped to [v_min, v_max]   (SATURATION)
 *                sat[a] = 1 when the DAC range or the actuator limits clipped (SATURATION on)
 *                d   = V - bias
 *   hysteresis   y_j <- max(d - r_j, min(d + r_j, y_j)),  h = sum_j w_j y_j   (HYSTERESIS, else h = d)
 *                (Prandtl-Ishlinskii play operators, thresholds r_j [V], weights w_j)
 *                Evaluated lazily when 0 <= r_0 <= r_1 <= ... (the usual case): a move of d
 *                in direction s drags a prefix j < P of the operators (y_j = d - s r_j: the
 *                play recursion's values, bit for bit) and leaves the rest unchanged, so
 *                h = W_P d + (sum_{j>=P} w_j y_j - s S_P) with the prefix sums W_P = sum_{j<P} w_j,
 *                S_P = sum_{j<P} w_j r_j; P grows while d - s r_P passes y_P (same comparison
 *                as the recursion), a reversal of s writes the dragged y_j back and restarts at
 *                P = 0, and an unchanged d leaves h unchanged. Equal to the recursion up to
 *                the rounding of the sums; unsorted thresholds run the plain recursion.
 *   creep        z_i <- z_i + alpha_i (e - z_i),  e = h / gain,
 *                w   = e + sum_i a_i z_i           (CREEP, else w = e)
 *                (relaxations with alpha_i = 1 - exp(-T / tau_i); w is held over the period;
 *                evaluated as zeta_i = a_i z_i <- (1 - alpha_i) zeta_i + a_i alpha_i e,
 *                w = e + sum_i zeta_i in increasing i)
 *   linear part  M substeps (M = oversample) of the block-diagonal, exactly ZOH-discretized
 *                system, x <- Phi x + Gamma w  (Phi block diagonal: blocks of block_size[b]);
 *                the outputs at the end of a substep, C x_new + D w, are evaluated as
 *                sum_b (C_b Phi_b) x_b,old + (D + sum_b C_b Gamma_b) w for the 1x1 and 2x2
 *                blocks (the drive then reaches the outputs through one multiply-add) and as
 *                C_b x_b,new for larger blocks.
 * and in ns_stage_sample, at t = kT (just before the new DAC value takes effect):
 *   s_a[j]       = c_v[a,:] x + d_v[a,:] w_held   at every substep j (kept in a ring buffer)
 *   v_a          = s_a[kM - delay_sub[a]] + drift_a / sensor_gain_a        (sensor delay)
 *                + noise_sigma_v * N(0,1)                                    (NOISE)
 *   ADC          v_adc = v_a rounded to adc_lsb within the codes [-R, R - lsb] (QUANTIZATION),
 *                or clipped to [-R, R]                                        (SATURATION only)
 *                (w_held: the drive of the period that ends at kT)
 *   position     p_a = c_p[a,:] x + d_p[a,:] w_held + drift_a                 [m]
 *   drift        drift_a = rate_a * kT + o_a(kT)                               (DRIFT)
 *                o_a: Ornstein-Uhlenbeck knots every D = drift_decim samples,
 *                o_a[K+1] = phi_a o_a[K] + innov_a N(0,1) (phi, innov for the interval D*T, exact),
 *                o_a[0] = sigma_a N(0,1) (stationary), linear between knots
 * Random streams: noise and drift have separate xoshiro256** generators seeded from
 * splitmix64(seed): one normal per axis per sample, x then y, only when the effect is on.
 *
 * Memory: the cfg (coefficients) and the work buffer (ns_stage_work_len doubles) belong to
 * the caller and must outlive the stage; nothing is allocated.
 */
#ifndef NANOSCAN_NS_STAGE_H
#define NANOSCAN_NS_STAGE_H

#include <stddef.h>
#include <stdint.h>
#include "nanoscan/ns_common.h"
#include "nanoscan/ns_rng.h"

#ifdef __cplusplus
extern "C" {
#endif

#define NS_FX_HYSTERESIS   (1u << 0)
#define NS_FX_CREEP        (1u << 1)
#define NS_FX_DRIFT        (1u << 2)
#define NS_FX_NOISE        (1u << 3)
#define NS_FX_QUANTIZATION (1u << 4)
#define NS_FX_SATURATION   (1u << 5)
#define NS_FX_DELAY        (1u << 6)   /* used by ns_sim_run: one-sample computation delay */
#define NS_FX_ALL          (0x7Fu)

#define NS_STAGE_MAX_DELAY 4096        /* substeps */
#define NS_STAGE_MAX_OVERSAMPLE 256

/* One axis: converters, amplifier, actuator nonlinearity, sensor, drift. */
typedef struct {
    double dac_range_v, dac_lsb_v;             /* DAC: +-range, one step */
    double amp_gain, amp_bias_v, v_min, v_max; /* V = bias + gain*u in [v_min, v_max] */
    int n_play;                                /* play operators (0 = none) */
    const double *play_r;                      /* thresholds [V of d], n_play */
    const double *play_w;                      /* weights, n_play */
    int n_creep;                               /* creep relaxations (0 = none) */
    const double *creep_a;                     /* weights, n_creep */
    const double *creep_alpha;                 /* 1 - exp(-T/tau_i), n_creep */
    double sensor_gain_m_per_v;                /* m/V */
    double noise_sigma_v;                      /* at the ADC [V] */
    double adc_range_v, adc_lsb_v;
    double drift_rate_m_per_s;                 /* linear drift */
    double drift_phi;                          /* OU: exp(-T/tau) */
    double drift_sigma_m;                      /* OU stationary sigma */
    double drift_innov_m;                      /* OU: sigma*sqrt(1 - phi^2) */
} ns_axis_cfg;

/* The whole stage. Linear part: n_states states in n_blocks diagonal blocks. */
typedef struct {
    double dt_s;               /* controller period T [s] */
    int oversample;            /* M >= 1 substeps per T */
    int n_states, n_blocks;
    const int *block_size;     /* n_blocks, sizes >= 1 in non-decreasing order, summing to n_states */
    const double *phi;         /* concatenated row-major blocks, sum block_size^2 */
    const double *gamma;       /* n_states x 2, row-major (inputs w_x, w_y) */
    const double *c_v;         /* 2 x n_states: pre-delay sensor output [V] */
    const double *c_p;         /* 2 x n_states: true position [m] (without drift) */
    double d_v[4], d_p[4];     /* 2x2 row-major feed-through from the held drive */
    int delay_sub[2];          /* sensor transport delay of each output [substeps] */
    int drift_decim;           /* D >= 1: the OU wander is drawn every D samples (drift_phi and
                                  drift_innov_m are for D*T) and interpolated linearly between */
    ns_axis_cfg axis[2];
} ns_stage_cfg;

/* PRIVATE: the working state and the caches of one ns_stage, set up by ns_stage_init and
 * ns_stage_reset from the cfg and the work buffer and used by the step paths
 * (csrc/src/ns_kernels.h). Not part of the API: its fields change with the
 * implementation; only the core and its tests (csrc/tests) read or write them. */
typedef struct {
    double *x;                 /* n_states */
    double *xn;                /* scratch, max block size */
    double *ring;              /* 2 x ring_len */
    double *play[2];           /* n_play per axis (entries below hyst_p[a] are stale, see below) */
    double *play_wsum[2];      /* n_play + 1 per axis: sum_{j<P} w_j */
    double *play_wrsum[2];     /* n_play + 1 per axis: sum_{j<P} w_j r_j */
    int hyst_lazy[2];          /* 1: thresholds sorted, 0 <= r_0 <= r_1 <= ...: lazy play update */
    int hyst_p[2];             /* operators 0..P-1 are dragged: y_j = d - s r_j */
    int hyst_s[2];             /* s: direction of the current move (+1, -1; 0 at rest) */
    double hyst_d[2];          /* last actuator input d */
    double hyst_tail[2];       /* sum_{j>=P} w_j y_j */
    double hyst_h[2];          /* last output h */
    double hyst_gw[2], hyst_c[2]; /* h = hyst_gw d + hyst_c while P and s hold */
    double *creep_z;           /* 2 n_creep2: scaled creep states zeta_i, (x, y) interleaved */
    double *creep_c;           /* 4 n_creep2: (beta_x, beta_y, gamma_x, gamma_y) per term */
    int n_creep2;              /* max of the axes' n_creep */
    double creep_gsum[2];      /* sum_i gamma_i per axis */
    int ring_len, head;
    int n1, n2;                /* leading 1x1 and 2x2 blocks, repacked into pack */
    int n1s, n2k;              /* of which 1x1 blocks stepped alone, and 2x2 kernel blocks */
    double *pack;              /* 7 n1 + 16 n2 coefficients in step order */
    double w[2];               /* drive held over the current period */
    double out[4];             /* s_x, s_y (pre-delay), p_x, p_y (no drift) at the current instant */
    double hw_v[4], hw_p[4];   /* D + sum_b C_b Gamma_b over the 1x1 and 2x2 blocks, (x, y) per input */
    double ou[2], ou_next[2], ou_slope[2]; /* OU knots and the slope per sample between them */
    int ou_j;                  /* samples since the last knot */
    int sampled;               /* 1 after _sample, 0 after _step */
    int adc_clip;              /* bit a: ADC of axis a clipped at the last _sample */
    double inv_dac_lsb[2], inv_adc_lsb[2], inv_gain[2], inv_sensor_gain[2];
    double act_lsb[2], act_qhi[2], act_hi[2], act_lo[2];   /* DAC: lsb, R - lsb, R, -R */
    double act_gain[2], act_bias[2], act_vmin[2], act_vmax[2];
    double adc_lsb[2], adc_qhi[2], adc_hi[2], adc_lo[2];   /* ADC: lsb, R - lsb, R, -R */
    double drift_rate[2], noise_sigma[2];
    ns_rng rng_noise, rng_drift;
    int avx;                   /* 1: _step and ns_sim_run go to the AVX build (set by ns_stage_init
                                  when the CPU has AVX; bit-identical to the SSE2/scalar builds) */
} ns_stage_private;

/* One simulated stage. Caller-owned; bind it with ns_stage_init. */
typedef struct {
    const ns_stage_cfg *cfg;   /* the coefficients (caller-owned, outlive the stage) */
    unsigned flags;            /* effects in force (NS_FX_*) */
    uint64_t k;                /* samples taken since the last reset */
    ns_stage_private priv;     /* PRIVATE (see ns_stage_private): do not use */
} ns_stage;

/* Return the number of doubles of work buffer ns_stage_init needs (0 if cfg is invalid). */
size_t ns_stage_work_len(const ns_stage_cfg *cfg);

/* Check cfg (sizes, pointers, finite coefficients): NS_OK or NS_ERR_ARG. */
ns_status ns_stage_check(const ns_stage_cfg *cfg);

/* Bind cfg and work, and reset with seed and flags (NS_FX_*). */
ns_status ns_stage_init(ns_stage *st, const ns_stage_cfg *cfg, double *work, size_t work_len,
                        uint64_t seed, unsigned flags);

/* Back to rest (zero state, actuator at its bias, t = 0), re-seeded. */
ns_status ns_stage_reset(ns_stage *st, uint64_t seed);

/* ADC reading v_adc[2] [V] and true position pos_m[2] [m] at the current sample. Either
 * output may be NULL. NS_ERR_NONFINITE if the stage output is not finite. */
ns_status ns_stage_sample(ns_stage *st, double *v_adc, double *pos_m);

/* Apply DAC values u[2] [V] for one period and advance one sample. u_dac (may be NULL)
 * receives the value actually converted; saturated (may be NULL) gets 1 per axis where
 * the DAC range or the actuator limits clipped. NS_ERR_NONFINITE if u is not finite. */
ns_status ns_stage_step(ns_stage *st, const double *u, double *u_dac, int *saturated);

/* ADC clip flags of the last _sample (bit a set: axis a clipped). */
int ns_stage_adc_clipped(const ns_stage *st);

#ifdef __cplusplus
}
#endif
#endif
