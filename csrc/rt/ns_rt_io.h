/* nanoscan reference real-time loop: the converter I/O interface.
 *
 * A backend is two functions the loop calls once per sample, in this order:
 *     read_sensors(ctx, v)   v[2]: sensor (ADC) volts for this sample, x then y
 *     write_drives(ctx, u)   u[2]: amplifier-input (DAC) volts, x then y
 * plus open/close around the run. Both run inside the real-time cycle: they must not
 * allocate, block on other threads or make system calls that can sleep. They return
 * NS_RT_OK or a negative NS_RT_E* code; the loop then stops, writes zero drives once
 * (the actuators return to their bias) and reports the sample.
 *
 * Timing contract: read_sensors returns the conversion that belongs to the current
 * period (start it, or trigger it from the card's own clock, at the deadline); the value
 * written by write_drives is converted by the next period's update (the one-sample
 * computation delay of the stage model's converters.computation_delay_samples = 1).
 *
 * Backends in this directory:
 *     ns_rt_sim.c   the simulated stage of nanoscan (ns_stage.h) in-process
 *     ns_rt_card.c  a template for a real converter card (fill in the TODOs)
 */
#ifndef NANOSCAN_NS_RT_IO_H
#define NANOSCAN_NS_RT_IO_H

#ifdef __cplusplus
extern "C" {
#endif

#define NS_RT_OK        0
#define NS_RT_EIO      (-1)   /* the converter reported an error */
#define NS_RT_EARG     (-2)   /* bad argument or configuration */
#define NS_RT_ENOTIMPL (-3)   /* backend not implemented on this build */
#define NS_RT_ERANGE   (-4)   /* a reading or drive is not finite */

typedef struct {
    const char *name;
    void *ctx;
    /* Prepare the converters for fs_hz; called before the loop (may allocate, may sleep). */
    int (*open)(void *ctx, double fs_hz);
    /* Sensor volts v[2] of this sample. */
    int (*read_sensors)(void *ctx, double v[2]);
    /* Drive volts u[2] (already saturated by the controller). */
    int (*write_drives)(void *ctx, const double u[2]);
    /* Release the converters; called after the loop. */
    void (*close)(void *ctx);
} ns_rt_io;

#ifdef __cplusplus
}
#endif
#endif
