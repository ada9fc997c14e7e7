#include <stdio.h>
#include <string.h>
#include "nanoscan/ns_common.h"

int main(void) {
    if (strcmp(ns_version(), "0.1.0") != 0) {
        fprintf(stderr, "unexpected version %s\n", ns_version());
        return 1;
    }
    printf("test_common: ok\n");
    return 0;
}
