/* This machine's FMA peak per core: 12 independent FMA chains, the bound the packed GEMM's
 * GFLOP/s is compared with. Built with AVX2 + FMA it runs ymm chains (8 lanes); built with
 * AVX-512F, zmm chains (16 lanes), the bound of the avx512 kernel family. Run one copy, then
 * two at once for both cores:
 *
 *     gcc -O2 -mavx2 -mfma tools/fma_peak.c -o /tmp/fma_peak && /tmp/fma_peak
 *     gcc -O2 -mavx512f -mfma tools/fma_peak.c -o /tmp/fma_peak512 && /tmp/fma_peak512
 *     /tmp/fma_peak & /tmp/fma_peak; wait
 */
#include <immintrin.h>
#include <stdio.h>
#include <time.h>

#ifdef __AVX512F__
#define LANES 16
typedef __m512 vec;
#define SET1 _mm512_set1_ps
#define FMADD _mm512_fmadd_ps
#define STOREU _mm512_storeu_ps
#else
#define LANES 8
typedef __m256 vec;
#define SET1 _mm256_set1_ps
#define FMADD _mm256_fmadd_ps
#define STOREU _mm256_storeu_ps
#endif

int main(void) {
    vec a[12];
    const vec b = SET1(1.0000001f), c = SET1(0.999999f);
    for (int i = 0; i < 12; i++) a[i] = SET1((float)i);
    const long n = 400000000;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long k = 0; k < n; k++) {
#pragma GCC unroll 12
        for (int i = 0; i < 12; i++) a[i] = FMADD(a[i], b, c);
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    const double s = (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
    float sum = 0.0f;
    for (int i = 0; i < 12; i++) {
        float v[LANES];
        STOREU(v, a[i]);
        sum += v[0];
    }
    /* 12 chains x LANES lanes x 2 flops per step; the sum keeps the loop from being removed. */
    printf("%d lanes: %.1f GFLOP/s (checksum %g)\n", LANES, (double)n * 12 * LANES * 2 / s / 1e9, sum);
    return 0;
}
