/* This machine's FMA peak per core: 12 independent ymm FMA chains (AVX2 + FMA), the bound the
 * packed GEMM's GFLOP/s is compared with. Run one copy, then two at once for both cores:
 *
 *     gcc -O2 -mavx2 -mfma tools/fma_peak.c -o /tmp/fma_peak && /tmp/fma_peak
 *     /tmp/fma_peak & /tmp/fma_peak; wait
 */
#include <immintrin.h>
#include <stdio.h>
#include <time.h>

int main(void) {
    __m256 a[12];
    const __m256 b = _mm256_set1_ps(1.0000001f), c = _mm256_set1_ps(0.999999f);
    for (int i = 0; i < 12; i++) a[i] = _mm256_set1_ps((float)i);
    const long n = 400000000;
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (long k = 0; k < n; k++) {
#pragma GCC unroll 12
        for (int i = 0; i < 12; i++) a[i] = _mm256_fmadd_ps(a[i], b, c);
    }
    clock_gettime(CLOCK_MONOTONIC, &t1);
    const double s = (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
    float sum = 0.0f;
    for (int i = 0; i < 12; i++) {
        float v[8];
        _mm256_storeu_ps(v, a[i]);
        sum += v[0];
    }
    /* 12 chains x 8 lanes x 2 flops per step; the sum keeps the loop from being removed. */
    printf("%.1f GFLOP/s (checksum %g)\n", (double)n * 12 * 16 / s / 1e9, sum);
    return 0;
}
