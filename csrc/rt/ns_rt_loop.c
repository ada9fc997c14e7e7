/* nanoscan reference real-time loop (Linux): a generated controller at a fixed rate.
 *
 * Build: see csrc/rt/CMakeLists.txt (the controller is bound at compile time with
 *   -DNS_RT_PREFIX=<prefix> -DNS_RT_HEADER="\"<prefix>.h\"" -DNS_RT_STAGE_HEADER="\"<prefix>_stage.h\"").
 *
 * Each cycle k, paced by absolute deadlines t_k = t_0 + k T on CLOCK_MONOTONIC:
 *     clock_nanosleep(TIMER_ABSTIME, t_k)        wake-up latency = t_wake - t_k
 *     io.read_sensors(v)                         v[k]
 *     r[k] = reference (X triangle, Y still)     sensor volts
 *     PREFIX_step(r, v, u)                       compute time = its duration
 *     io.write_drives(u)
 *     log latency, compute and cycle work (preallocated, locked buffers)
 * A cycle whose work ends after t_{k+1} is an overrun: the deadlines already past are
 * skipped (counted as missed) and the loop resumes at the next one, keeping the phase of
 * the time base; it never bursts through a backlog.
 * --spin-us U sleeps only to U us before each deadline and polls the clock for the rest:
 * for kernels or VMs whose timer wake-up latency is a large part of the 25 us period
 * (one core is then busy; on PREEMPT_RT with isolcpus, plain sleeping is the norm).
 *
 * Real-time setup (each step reports clearly when it is not permitted, and the run goes on):
 *   mlockall(MCL_CURRENT | MCL_FUTURE) and pre-faulted buffers (no page faults in the loop),
 *   SCHED_FIFO at --priority, optional --cpu affinity. Needs root or CAP_SYS_NICE and
 *   CAP_IPC_LOCK (or rtprio / memlock limits in /etc/security/limits.conf).
 *
 * --replay IN [--out OUT] [--repeat R] runs the simulated backend without sleeping over a
 * reference file (N x 2 float64 r in sensor volts, replayed R times back to back) and writes
 * N R x 11 float64 rows [pos_x pos_y v_x v_y u_x u_y udac_x udac_y d_x d_y fault]: the closed
 * loop with the generated code in it (d: the dither added to u; fault: PREFIX_fault, 0 without
 * a watchdog). --clear-at K calls PREFIX_clear_fault before the step of sample K (replay only).
 * Without --out it prints the samples, the first fault and its sample.
 *
 * --csv FILE (timed run and replay) writes the drift monitor's log (docs/safety.md):
 *     t,r_x,r_y,v_x,v_y,u_x,u_y,fault
 * t [s] from the first sample, r and v in sensor volts, u the drive the converter holds over
 * this sample's period [V] (dither included): the value written at the previous sample with the
 * one-sample computation delay (--delay 1, the card's timing contract), the one written now with
 * --delay 0; the convention of `scan --out` (its control), which the drift model assumes. fault the watchdog's latched code after the step; `nanoscan check FILE --controller C.json`
 * reads it. The timed run keeps it in a preallocated buffer and writes it after the loop.
 *
 * --dither-mv RMS adds the drift monitor's drive dither (nanoscan.robust.drift.dither: a
 * multisine of period 0.1 s, X on the even and Y on the odd 10 Hz tones, RMS mV per axis) to
 * the drive: one period is generated at export into PREFIX_dither_table (PREFIX_stage.c) and
 * scaled here, an O(1) table read per sample. The sum is clipped to the controller's output
 * limits; after a watchdog trip no dither is added (the safe state's drive is written as is).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <math.h>
#include <sched.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

#include "ns_rt_io.h"
#include "ns_rt_sim.h"

#if !defined(NS_RT_PREFIX) || !defined(NS_RT_PREFIX_UPPER) || !defined(NS_RT_HEADER) || !defined(NS_RT_STAGE_HEADER)
#error "define NS_RT_PREFIX, NS_RT_PREFIX_UPPER, NS_RT_HEADER and NS_RT_STAGE_HEADER (see CMakeLists.txt)"
#endif
#include NS_RT_HEADER
#include NS_RT_STAGE_HEADER

#define NS_RT_CAT_(a, b) a##b
#define NS_RT_CAT(a, b) NS_RT_CAT_(a, b)
#define CTRL(name) NS_RT_CAT(NS_RT_PREFIX, name)
#define CTRLU(name) NS_RT_CAT(NS_RT_PREFIX_UPPER, name)
#define NS_RT_STR_(x) #x
#define NS_RT_STR(x) NS_RT_STR_(x)

typedef CTRL(_t) ctrl_t;
typedef CTRL(_real_t) real_t;

void ns_rt_card_io(ns_rt_io *io);

static int64_t ts_ns(const struct timespec *t) { return (int64_t)t->tv_sec * 1000000000LL + t->tv_nsec; }

static int64_t now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return ts_ns(&t);
}

static void ts_add(struct timespec *t, long ns)
{
    t->tv_nsec += ns;
    while (t->tv_nsec >= 1000000000L) {
        t->tv_nsec -= 1000000000L;
        t->tv_sec++;
    }
}

static int cmp_i64(const void *a, const void *b)
{
    int64_t x = *(const int64_t *)a, y = *(const int64_t *)b;
    return (x > y) - (x < y);
}

/* Percentile q in [0, 1] of a sorted array (nearest rank). */
static int64_t pct(const int64_t *s, long n, double q)
{
    long i;
    if (n <= 0) return 0;
    i = (long)ceil(q * (double)n) - 1;
    if (i < 0) i = 0;
    if (i >= n) i = n - 1;
    return s[i];
}

static void report(const char *what, const char *key, int64_t *a, long n, double unit, const char *uname)
{
    qsort(a, (size_t)n, sizeof *a, cmp_i64);
    printf("%-22s p50 %9.3f  p90 %9.3f  p99 %9.3f  p99.9 %9.3f  max %9.3f %s\n", what,
           pct(a, n, 0.5) / unit, pct(a, n, 0.9) / unit, pct(a, n, 0.99) / unit, pct(a, n, 0.999) / unit,
           (double)a[n - 1] / unit, uname);
    printf("summary %s_p50_ns=%lld %s_p99_ns=%lld %s_max_ns=%lld\n", key, (long long)pct(a, n, 0.5), key,
           (long long)pct(a, n, 0.99), key, (long long)a[n - 1]);
}

static void usage(const char *argv0)
{
    fprintf(stderr,
            "usage: %s [--seconds S] [--backend sim|card] [--scan-hz F] [--amp-um A] [--log FILE]\n"
            "          [--priority P] [--cpu N] [--no-rt] [--spin-us U] [--seed N] [--effects MASK] [--delay 0|1]\n"
            "          [--csv FILE] [--dither-mv RMS]\n"
            "       %s --replay IN.bin [--out OUT.bin] [--repeat R] [--clear-at K] [--csv FILE] [--dither-mv RMS]\n"
            "          [--seed N] [--effects MASK] [--delay 0|1]\n",
            argv0, argv0);
}

static int step_ctrl(ctrl_t *c, const double r[2], const double v[2], double u[2])
{
    real_t rr[2], vv[2], uu[2];
    int st;
    rr[0] = (real_t)r[0]; rr[1] = (real_t)r[1];
    vv[0] = (real_t)v[0]; vv[1] = (real_t)v[1];
    st = CTRL(_step)(c, rr, vv, uu);
    u[0] = (double)uu[0];
    u[1] = (double)uu[1];
    return st;
}

/* The watchdog's latched fault code after the step (0 when the controller has none). */
static int ctrl_fault(const ctrl_t *c)
{
#if CTRLU(_WATCHDOG)
    return CTRL(_fault)(c);
#else
    (void)c;
    return 0;
#endif
}

/* Add the dither of sample k (scale x one period of the table) to u, clipped to the controller's
 * output limits; d receives the dither added (0 after a trip, or with scale 0). O(1), no libm. */
static void add_dither(const ctrl_t *c, long k, double scale, int fault, double u[2], double d[2])
{
    int j;
    const long i = k % CTRLU(_DITHER_PERIOD);
    for (j = 0; j < 2; j++) {
        double w;
        d[j] = (scale != 0.0 && !fault) ? scale * CTRL(_dither_table)[i][j] : 0.0;
        w = u[j] + d[j];
        if (d[j] != 0.0) u[j] = w > (double)c->u_max[j] ? (double)c->u_max[j]
                                  : (w < (double)c->u_min[j] ? (double)c->u_min[j] : w);
    }
}

/* With the dither on, the watchdog's envelope is the one derived with the dither (PREFIX_WD_E_MAX_DITHER_*);
 * called after PREFIX_init and after each PREFIX_clear_fault (which restores the plain envelope). */
static void dither_envelope(ctrl_t *c, double dither_v)
{
#if CTRLU(_WATCHDOG)
    if (dither_v > 0.0) {
        c->wd_e_max[0] = CTRLU(_WD_E_MAX_DITHER_X);
        c->wd_e_max[1] = CTRLU(_WD_E_MAX_DITHER_Y);
    }
#else
    (void)c;
    (void)dither_v;
#endif
}

/* The dither the watchdog admits: 0, or 2 with the message. */
static int check_dither(double dither_v)
{
#if CTRLU(_WATCHDOG)
    if (dither_v > CTRLU(_WD_DITHER_RMS_V) * (1.0 + 1e-9)) {
        fprintf(stderr, "ns_rt_loop: --dither-mv must be in [0, %g] mV rms with this watchdog (its envelope is "
                "derived with that dither); got %g\n", CTRLU(_WD_DITHER_RMS_V) * 1e3, dither_v * 1e3);
        return 2;
    }
#else
    (void)dither_v;
#endif
    return 0;
}

/* One row of the drift monitor's CSV log (the module comment). */
static void csv_row(FILE *f, double t, const double r[2], const double v[2], const double u[2], int fault)
{
    fprintf(f, "%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%d\n", t, r[0], r[1], v[0], v[1], u[0], u[1], fault);
}

static const char CSV_HEADER[] = "t,r_x,r_y,v_x,v_y,u_x,u_y,fault\n";

/* The command line. */
typedef struct {
    double seconds, scan_hz, amp_um;
    const char *backend, *log_path, *replay_in, *replay_out, *csv_path;
    int priority, cpu, try_rt, delay;
    long spin_ns, repeat, clear_at;
    double dither_v;
    uint64_t seed;
    unsigned flags;
} rt_opts;

/* The per-cycle log (preallocated, pre-faulted) and the overrun counts. */
typedef struct {
    int64_t *lat, *comp, *work;
    double *rows;            /* with --csv: 7 per cycle (r, v, u, fault) */
    long n, k, overruns, missed;
} rt_log;

/* Parse argv into o (defaults first): 0, or 2 after printing the usage. */
static int parse_args(int argc, char **argv, rt_opts *o)
{
    int i;
    o->seconds = 10.0; o->scan_hz = 100.0; o->amp_um = 4.5;
    o->backend = "sim"; o->log_path = o->replay_in = o->replay_out = o->csv_path = NULL;
    o->repeat = 1; o->clear_at = -1; o->dither_v = 0.0;
    o->priority = 80; o->cpu = -1; o->try_rt = 1; o->delay = 1;
    o->spin_ns = 0; o->seed = 0; o->flags = NS_FX_ALL & ~NS_FX_DELAY;
    for (i = 1; i < argc; i++) {
        const char *a = argv[i];
        const char *val = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--no-rt")) { o->try_rt = 0; continue; }
        if (!val) { usage(argv[0]); return 2; }
        if (!strcmp(a, "--seconds")) o->seconds = atof(val);
        else if (!strcmp(a, "--backend")) o->backend = val;
        else if (!strcmp(a, "--scan-hz")) o->scan_hz = atof(val);
        else if (!strcmp(a, "--amp-um")) o->amp_um = atof(val);
        else if (!strcmp(a, "--log")) o->log_path = val;
        else if (!strcmp(a, "--priority")) o->priority = atoi(val);
        else if (!strcmp(a, "--cpu")) o->cpu = atoi(val);
        else if (!strcmp(a, "--seed")) o->seed = strtoull(val, NULL, 10);
        else if (!strcmp(a, "--effects")) o->flags = (unsigned)strtoul(val, NULL, 0);
        else if (!strcmp(a, "--delay")) o->delay = atoi(val);
        else if (!strcmp(a, "--spin-us")) o->spin_ns = (long)llround(atof(val) * 1e3);
        else if (!strcmp(a, "--replay")) o->replay_in = val;
        else if (!strcmp(a, "--out")) o->replay_out = val;
        else if (!strcmp(a, "--csv")) o->csv_path = val;
        else if (!strcmp(a, "--dither-mv")) o->dither_v = atof(val) * 1e-3;
        else if (!strcmp(a, "--repeat")) o->repeat = atol(val);
        else if (!strcmp(a, "--clear-at")) o->clear_at = atol(val);
        else { usage(argv[0]); return 2; }
        i++;
    }
    if (o->replay_out && !o->replay_in) { usage(argv[0]); return 2; }
    if (!(o->dither_v >= 0.0 && o->dither_v <= 1.0)) {
        fprintf(stderr, "ns_rt_loop: --dither-mv must be in [0, 1000] mV rms; got %g\n", o->dither_v * 1e3);
        return 2;
    }
    if (!(o->repeat >= 1)) {
        fprintf(stderr, "ns_rt_loop: --repeat must be >= 1; got %ld\n", o->repeat);
        return 2;
    }
    return 0;
}

/* The replay's files: the reference (read whole), the binary trajectories, the CSV log. */
typedef struct {
    double *ref;
    long n;
    FILE *fo, *fc;
} replay_io;

/* Open the replay's files (all before the loop): 0, or 2 with the message. */
static int replay_open(const rt_opts *o, replay_io *f)
{
    FILE *fi = fopen(o->replay_in, "rb");
    long cap = 1 << 16;
    memset(f, 0, sizeof *f);
    if (!fi) {
        fprintf(stderr, "ns_rt_loop: cannot open %s: %s\n", o->replay_in, strerror(errno));
        return 2;
    }
    f->ref = (double *)malloc(sizeof(double) * 2 * (size_t)cap);
    while (f->ref) {
        const size_t got = fread(f->ref + 2 * f->n, sizeof(double) * 2, (size_t)(cap - f->n), fi);
        f->n += (long)got;
        if (f->n < cap) break;
        cap *= 2;
        f->ref = (double *)realloc(f->ref, sizeof(double) * 2 * (size_t)cap);
    }
    fclose(fi);
    if (!f->ref) {
        fprintf(stderr, "ns_rt_loop: cannot hold the reference %s in memory\n", o->replay_in);
        return 2;
    }
    f->fo = o->replay_out ? fopen(o->replay_out, "wb") : NULL;
    f->fc = o->csv_path ? fopen(o->csv_path, "w") : NULL;
    if ((o->replay_out && !f->fo) || (o->csv_path && !f->fc)) {
        fprintf(stderr, "ns_rt_loop: cannot write %s: %s\n", f->fo ? o->csv_path : o->replay_out, strerror(errno));
        return 2;
    }
    if (f->fc) fputs(CSV_HEADER, f->fc);
    return 0;
}

static void replay_close(replay_io *f)
{
    if (f->fo) fclose(f->fo);
    if (f->fc) fclose(f->fc);
    free(f->ref);
}

/* The replay's closed loop (module comment): the status; *k samples run, *trip the first fault's sample. */
static int replay_loop(const rt_opts *o, const replay_io *f, ns_rt_sim *sim, ns_rt_io *io, long *k, long *trip,
                       int *first)
{
    static ctrl_t c;
    const double scale = o->dither_v / CTRLU(_DITHER_RMS_V), fs = CTRLU(_FS_HZ);
    double row[11], u[2], held[2] = {0.0, 0.0};
    int st = NS_RT_OK;
    long rep, i;
    CTRL(_init)(&c);
    dither_envelope(&c, o->dither_v);
    *k = 0; *trip = -1; *first = 0;
    for (rep = 0; rep < o->repeat && st == NS_RT_OK; rep++)
        for (i = 0; i < f->n; i++) {
            const double *r = f->ref + 2 * i;
            int fault;
#if CTRLU(_WATCHDOG)
            if (*k == o->clear_at) {
                CTRL(_clear_fault)(&c);
                dither_envelope(&c, o->dither_v);
            }
#endif
            if ((st = io->read_sensors(io->ctx, row + 2)) != NS_RT_OK) break;
            row[0] = sim->pos[0];
            row[1] = sim->pos[1];
            step_ctrl(&c, r, row + 2, u);
            fault = ctrl_fault(&c);
            add_dither(&c, *k, scale, fault, u, row + 8);
            if (fault && *trip < 0) { *trip = *k; *first = fault; }
            row[4] = u[0];
            row[5] = u[1];
            row[6] = *k > 0 ? sim->u_dac[0] : 0.0;  /* DAC value converted over the previous period */
            row[7] = *k > 0 ? sim->u_dac[1] : 0.0;
            row[10] = (double)fault;
            if ((st = io->write_drives(io->ctx, u)) != NS_RT_OK) break;
            if (f->fo && fwrite(row, sizeof(double), 11, f->fo) != 11) { st = NS_RT_EIO; break; }
            if (f->fc) csv_row(f->fc, (double)*k / fs, r, row + 2, o->delay ? held : u, fault);
            held[0] = u[0];
            held[1] = u[1];
            ++*k;
        }
    return st;
}

static int replay(const rt_opts *o)
{
    ns_rt_sim sim;
    ns_rt_io io;
    replay_io f;
    long k, trip;
    int st, first;
    if (ns_rt_sim_init(&sim, &io, CTRL(_stage_cfg)(), o->seed, o->flags, o->delay) != NS_RT_OK) {
        fprintf(stderr, "ns_rt_loop: the simulated stage configuration is invalid\n");
        return 2;
    }
    if (io.open(io.ctx, CTRLU(_FS_HZ)) != NS_RT_OK) {
        fprintf(stderr, "ns_rt_loop: controller rate %g Hz is not the stage's\n", (double)CTRLU(_FS_HZ));
        ns_rt_sim_free(&sim);
        return 2;
    }
    if ((st = replay_open(o, &f)) != 0) {
        replay_close(&f);
        ns_rt_sim_free(&sim);
        return st;
    }
    st = replay_loop(o, &f, &sim, &io, &k, &trip, &first);
    replay_close(&f);
    io.close(io.ctx);
    ns_rt_sim_free(&sim);
    if (st != NS_RT_OK) {
        fprintf(stderr, "ns_rt_loop: replay stopped at sample %ld (status %d)\n", k, st);
        return 1;
    }
    printf("replayed %ld samples\n", k);
    printf("summary samples=%ld fault=%d trip=%ld saturated_x=%ld saturated_y=%ld\n", k, first, trip,
           sim.saturated[0], sim.saturated[1]);
    return 0;
}

/* The ranges of a timed run: 0, or 2 with the message. */
static int check_opts(const rt_opts *o)
{
    if (!(o->seconds > 0 && o->seconds <= 3600)) {
        fprintf(stderr, "ns_rt_loop: --seconds must be in (0, 3600]; got %g\n", o->seconds);
        return 2;
    }
    if (!(o->priority >= 1 && o->priority <= 99)) {
        fprintf(stderr, "ns_rt_loop: --priority must be in [1, 99]; got %d\n", o->priority);
        return 2;
    }
    return 0;
}

/* Bind io to the backend named in o (the simulated stage in sim): 0, or 2 with the message. */
static int bind_backend(const rt_opts *o, ns_rt_sim *sim, ns_rt_io *io)
{
    if (!strcmp(o->backend, "sim")) {
        if (ns_rt_sim_init(sim, io, CTRL(_stage_cfg)(), o->seed, o->flags, o->delay) != NS_RT_OK) {
            fprintf(stderr, "ns_rt_loop: the simulated stage configuration is invalid\n");
            return 2;
        }
        return 0;
    }
    if (!strcmp(o->backend, "card")) {
        ns_rt_card_io(io);
        return 0;
    }
    fprintf(stderr, "ns_rt_loop: --backend must be sim or card; got '%s'\n", o->backend);
    return 2;
}

/* Allocate and pre-fault the log of n cycles: 0, or -1. */
static int log_alloc(rt_log *g, long n, int rows)
{
    memset(g, 0, sizeof *g);
    if (rows && !(g->rows = (double *)malloc(sizeof(double) * 7 * (size_t)n))) return -1;
    g->n = n;
    g->lat = (int64_t *)malloc(sizeof(int64_t) * (size_t)n);
    g->comp = (int64_t *)malloc(sizeof(int64_t) * (size_t)n);
    g->work = (int64_t *)malloc(sizeof(int64_t) * (size_t)n);
    if (!g->lat || !g->comp || !g->work) return -1;
    return 0;
}

static void log_prefault(rt_log *g)
{
    memset(g->lat, 0, sizeof(int64_t) * (size_t)g->n);
    memset(g->comp, 0, sizeof(int64_t) * (size_t)g->n);
    memset(g->work, 0, sizeof(int64_t) * (size_t)g->n);
    if (g->rows) memset(g->rows, 0, sizeof(double) * 7 * (size_t)g->n);
}

static void log_free(rt_log *g)
{
    free(g->lat);
    free(g->comp);
    free(g->work);
    free(g->rows);
}

/* Real-time setup (mlockall, CPU affinity, SCHED_FIFO), each step reported when refused. */
static void rt_setup(const rt_opts *o, int *locked, int *fifo)
{
    struct sched_param sp;
    *locked = *fifo = 0;
    if (!o->try_rt) return;
    if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0) *locked = 1;
    else
        printf("note: memory NOT locked (mlockall: %s); page faults may add latency. "
               "Run as root, or grant CAP_IPC_LOCK / raise 'memlock' in limits.conf.\n", strerror(errno));
    if (o->cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(o->cpu, &set);
        if (sched_setaffinity(0, sizeof set, &set) != 0)
            printf("note: cannot pin to CPU %d (%s)\n", o->cpu, strerror(errno));
    }
    memset(&sp, 0, sizeof sp);
    sp.sched_priority = o->priority;
    if (sched_setscheduler(0, SCHED_FIFO, &sp) == 0) *fifo = 1;
    else
        printf("note: SCHED_FIFO NOT permitted (%s): running under SCHED_OTHER, so the latencies "
               "below are not real-time figures. Run as root, or grant CAP_SYS_NICE / 'rtprio' in "
               "limits.conf.\n", strerror(errno));
}

/* Wait for the deadline next (sleeping to spin_ns before it and polling the rest when
 * spin_ns > 0); returns the wake-up time [ns]. */
static int64_t wait_deadline(const struct timespec *next, long spin_ns)
{
    int64_t t_wake;
    if (spin_ns > 0) {
        const int64_t t_dead = ts_ns(next);
        struct timespec early = *next;
        early.tv_nsec -= spin_ns % 1000000000L;
        early.tv_sec -= spin_ns / 1000000000L;
        if (early.tv_nsec < 0) { early.tv_nsec += 1000000000L; early.tv_sec--; }
        if (ts_ns(&early) > now_ns())
            while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &early, NULL) == EINTR) { }
        while ((t_wake = now_ns()) < t_dead) { }
        return t_wake;
    }
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, next, NULL) == EINTR) { }
    return now_ns();
}

/* The paced loop (module comment): g->k cycles run; the backend's status. */
static int run_cycles(ctrl_t *c, ns_rt_io *io, const rt_opts *o, double fs, rt_log *g)
{
    const long period_ns = (long)llround(1e9 / fs);
    const double ax = o->amp_um * 1e-6 / CTRLU(_SENSOR_GAIN_X_M_PER_V);
    const double per = fs / o->scan_hz;
    const double scale = o->dither_v / CTRLU(_DITHER_RMS_V);
    double r[2] = {0.0, 0.0}, v[2], u[2], d[2], held[2] = {0.0, 0.0};
    struct timespec next;
    int st = NS_RT_OK;
    clock_gettime(CLOCK_MONOTONIC, &next);
    ts_add(&next, 1000000L);   /* start 1 ms from now */
    for (g->k = 0; g->k < g->n; g->k++) {
        const int64_t t_dead = ts_ns(&next), t_wake = wait_deadline(&next, o->spin_ns);
        int64_t t0, t1, t_end;
        double ph;
        int fault;
        if ((st = io->read_sensors(io->ctx, v)) != NS_RT_OK) break;
        ph = fmod((double)g->k / per, 1.0);
        r[0] = ax * (ph < 0.5 ? 4.0 * ph - 1.0 : 3.0 - 4.0 * ph);
        t0 = now_ns();
        step_ctrl(c, r, v, u);
        fault = ctrl_fault(c);
        add_dither(c, g->k, scale, fault, u, d);
        t1 = now_ns();
        if ((st = io->write_drives(io->ctx, u)) != NS_RT_OK) break;
        t_end = now_ns();
        g->lat[g->k] = t_wake - t_dead;
        g->comp[g->k] = t1 - t0;
        g->work[g->k] = t_end - t_wake;
        if (g->rows) {
            double *w = g->rows + 7 * g->k;
            const double *h = o->delay ? held : u;   /* the drive held over this period (module comment) */
            w[0] = r[0]; w[1] = r[1]; w[2] = v[0]; w[3] = v[1]; w[4] = h[0]; w[5] = h[1]; w[6] = (double)fault;
        }
        held[0] = u[0];
        held[1] = u[1];
        ts_add(&next, period_ns);
        if (t_end > ts_ns(&next)) {
            /* overrun: skip the deadlines already past (keep the phase of the time base) */
            const long skip = (long)((t_end - ts_ns(&next)) / period_ns) + 1;
            g->overruns++;
            g->missed += skip;
            ts_add(&next, skip * period_ns);
        }
    }
    return st;
}

static void write_log(const char *path, const rt_log *g)
{
    FILE *f = fopen(path, "w");
    long i;
    if (!f) {
        fprintf(stderr, "ns_rt_loop: cannot write %s: %s\n", path, strerror(errno));
        return;
    }
    fprintf(f, "k,latency_ns,compute_ns,work_ns\n");
    for (i = 0; i < g->k; i++)
        fprintf(f, "%ld,%lld,%lld,%lld\n", i, (long long)g->lat[i], (long long)g->comp[i], (long long)g->work[i]);
    fclose(f);
}

static void write_csv(const char *path, const rt_log *g, double fs)
{
    FILE *f = fopen(path, "w");
    long i;
    if (!f) {
        fprintf(stderr, "ns_rt_loop: cannot write %s: %s\n", path, strerror(errno));
        return;
    }
    fputs(CSV_HEADER, f);
    for (i = 0; i < g->k; i++) {
        const double *w = g->rows + 7 * i;
        csv_row(f, (double)i / fs, w, w + 2, w + 4, (int)w[6]);
    }
    fclose(f);
}

static void print_report(rt_log *g, const ns_rt_io *io, const ns_rt_sim *sim, int fifo, int locked)
{
    if (g->k <= 0) return;
    report("wake-up latency [us]", "latency", g->lat, g->k, 1e3, "us");
    report("step compute [ns]", "compute", g->comp, g->k, 1.0, "ns");
    report("cycle work [us]", "work", g->work, g->k, 1e3, "us");
    printf("overruns: %ld of %ld cycles ended after the next deadline; %ld deadlines skipped\n", g->overruns, g->k,
           g->missed);
    printf("summary cycles=%ld overruns=%ld missed=%ld fifo=%d locked=%d\n", g->k, g->overruns, g->missed, fifo,
           locked);
    if (!strcmp(io->name, "sim"))
        printf("stage at the end: x %.4g um, y %.4g um; DAC/actuator saturated samples x %ld, y %ld\n",
               sim->pos[0] * 1e6, sim->pos[1] * 1e6, sim->saturated[0], sim->saturated[1]);
}

/* Open the backend, run the cycles, close it, write the log and the report: 0, or 1. */
static int timed_run(const rt_opts *o, ns_rt_io *io, const ns_rt_sim *sim, rt_log *g)
{
    static ctrl_t c;
    const double fs = CTRLU(_FS_HZ);
    int locked, fifo, st;
    rt_setup(o, &locked, &fifo);
    log_prefault(g);                /* pre-fault every page the loop touches */
    if ((st = io->open(io->ctx, fs)) != NS_RT_OK) {
        fprintf(stderr, "ns_rt_loop: backend %s: open failed (status %d%s)\n", io->name, st,
                st == NS_RT_ENOTIMPL ? ": fill in csrc/rt/ns_rt_card.c for your converter card" : "");
        return 1;
    }
    CTRL(_init)(&c);
    dither_envelope(&c, o->dither_v);
    printf("ns_rt_loop: controller %s (%s, %d states), backend %s, %.0f Hz, %.3g s = %ld cycles\n",
           NS_RT_STR(NS_RT_PREFIX), CTRLU(_SINGLE) ? "float32" : "float64", (int)CTRLU(_NX), io->name, fs,
           o->seconds, g->n);
    printf("scheduling: %s; memory: %s\n", fifo ? "SCHED_FIFO" : "SCHED_OTHER", locked ? "locked" : "not locked");
    st = run_cycles(&c, io, o, fs, g);
    if (st != NS_RT_OK) {
        double zero[2] = {0.0, 0.0};
        io->write_drives(io->ctx, zero);
        fprintf(stderr, "ns_rt_loop: backend %s failed at cycle %ld (status %d); drives set to 0 V\n",
                io->name, g->k, st);
    }
    io->close(io->ctx);
    if (o->log_path) write_log(o->log_path, g);
    if (o->csv_path) write_csv(o->csv_path, g, fs);
    print_report(g, io, sim, fifo, locked);
    return st == NS_RT_OK ? 0 : 1;
}

int main(int argc, char **argv)
{
    rt_opts o;
    ns_rt_sim sim;
    ns_rt_io io;
    rt_log g;
    long n;
    int st;
    if ((st = parse_args(argc, argv, &o)) != 0) return st;
    if ((st = check_dither(o.dither_v)) != 0) return st;
    if (o.replay_in) return replay(&o);
    if ((st = check_opts(&o)) != 0) return st;
    n = (long)llround(o.seconds * CTRLU(_FS_HZ));
    if ((st = bind_backend(&o, &sim, &io)) != 0) return st;
    if (log_alloc(&g, n, o.csv_path != NULL) != 0) {
        fprintf(stderr, "ns_rt_loop: cannot allocate the log for %ld cycles\n", n);
        st = 2;
    } else {
        st = timed_run(&o, &io, &sim, &g);
    }
    if (!strcmp(io.name, "sim")) ns_rt_sim_free(&sim);
    log_free(&g);
    return st;
}
