/* Minimal check macros for the C tests (each test is one executable run by ctest). */
#ifndef NS_CHECK_H
#define NS_CHECK_H
#include <math.h>
#include <stdio.h>

static int ns_failures = 0;

#define CHECK(cond) do { if (!(cond)) { \
    fprintf(stderr, "%s:%d: CHECK failed: %s\n", __FILE__, __LINE__, #cond); ns_failures++; } } while (0)

#define CHECK_CLOSE(a, b, tol) do { double a_ = (a), b_ = (b); \
    if (!(fabs(a_ - b_) <= (tol))) { \
        fprintf(stderr, "%s:%d: CHECK_CLOSE failed: %s = %.17g, %s = %.17g, tol %g\n", \
                __FILE__, __LINE__, #a, a_, #b, b_, (double)(tol)); ns_failures++; } } while (0)

#define CHECK_DONE(name) do { if (ns_failures) { fprintf(stderr, "%s: %d failure(s)\n", name, ns_failures); return 1; } \
    printf("%s: ok\n", name); return 0; } while (0)
#endif
