// What every vector kernel file of upperface_nn starts with: the x86 test (UPPERFACE_X86), the
// intrinsics, and the two GCC warnings these files silence. Included first after the standard
// headers, so that the pragmas cover the whole file.
#pragma once
#if defined(__x86_64__) || defined(__i386__)
#include <immintrin.h>
#define UPPERFACE_X86 1
#endif

// The vector helpers are internal and inlined: the ABI note about passing vectors does not apply.
#pragma GCC diagnostic ignored "-Wpsabi"
// GCC 12 flags the _mm256_undefined_*() placeholders inside its own AVX-512 extract intrinsics
// (clang, which builds the fuzz harnesses, has no such warning).
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"
#endif
