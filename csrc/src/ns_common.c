#include "nanoscan/ns_common.h"

const char *ns_version(void) { return "0.1.0"; }
