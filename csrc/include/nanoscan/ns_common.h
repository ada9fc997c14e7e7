/* nanoscan C99 core: common definitions.
 *
 * Conventions (CMSIS-DSP manner): caller-owned structs and buffers,
 * ns_<object>_init / _reset / _step, status codes instead of asserts,
 * const-correct pointers, no allocation anywhere in the core.
 */
#ifndef NANOSCAN_NS_COMMON_H
#define NANOSCAN_NS_COMMON_H

#ifdef __cplusplus
extern "C" {
#endif

typedef enum {
    NS_OK = 0,
    NS_ERR_ARG = -1,       /* a NULL pointer or a size out of range */
    NS_ERR_NONFINITE = -2, /* a state or output became NaN/inf */
    NS_ERR_CAPACITY = -3,  /* a caller buffer is too small */
    NS_DIVERGED = -4       /* a supervised loop stopped itself: it ran away (ns_sim.h) */
} ns_status;

/* Version of the core, "MAJOR.MINOR.PATCH". */
const char *ns_version(void);

#ifdef __cplusplus
}
#endif
#endif
