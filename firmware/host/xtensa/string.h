// Declarations of the four <string.h> functions the node core calls, for the ESP8266 build
// check only. Debian's gcc-xtensa-lx106 ships the compiler without a C library; the ESP8266
// Arduino core links newlib's versions of these on the real chip.
#ifndef FLEXTRACK_XTENSA_STRING_H
#define FLEXTRACK_XTENSA_STRING_H
#include <stddef.h>
extern "C" {
void* memcpy(void* dst, const void* src, size_t n);
void* memmove(void* dst, const void* src, size_t n);
void* memset(void* dst, int c, size_t n);
int memcmp(const void* a, const void* b, size_t n);
}
#endif
