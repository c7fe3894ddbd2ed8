/* Loaded first (LD_PRELOAD) by tests/native/sanitize.sh only: CasADi opens its plugins
 * (IPOPT, FATROP, ...) with RTLD_DEEPBIND, which the sanitizers' runtimes refuse
 * (google/sanitizers#611). This dlopen drops that one flag and calls the next dlopen
 * (the sanitizer's interceptor); nothing else changes. Never part of the product. */
#define _GNU_SOURCE
#include <dlfcn.h>

void *dlopen(const char *file, int mode) {
    static void *(*next)(const char *, int);
    if (!next) {
        next = (void *(*)(const char *, int))dlsym(RTLD_NEXT, "dlopen");
    }
    return next(file, mode & ~RTLD_DEEPBIND);
}
