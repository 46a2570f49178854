/* A C model of the AVX2 6x16 microkernel, to read a new x86-64 machine's ceiling in a minute
 * (docs/benchmark-history.md, session 10; DEVELOPERS.md). Not part of the build.
 *
 *   gcc -O3 -mavx2 -mfma tools/avx2_kernel_model.c -o /tmp/kmodel
 *   /tmp/kmodel KC PANELS STRIDE     e.g. 256 24 16 (A in L2), 256 200 16 (A from L3),
 *                                         231 40 1681 (B rows far apart and misaligned)
 *
 * Prints GFLOP/s (1 thread, second of two passes) of: a bare FMA loop (12 independent ymm
 * chains: the core's peak), the kernel with packed B (one step per trip, then four), and the
 * kernel reading B rows through an offset table (`micro_rows`), rows STRIDE floats apart.
 * A cycles through PANELS packed panels of 6 x KC; B is one KC x 16 block. */
#include <immintrin.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}

#define STEP(A, BP)                                                                        \
    {                                                                                      \
        __m256 b0 = _mm256_loadu_ps(BP), b1 = _mm256_loadu_ps((BP) + 8), x;               \
        x = _mm256_broadcast_ss(A + 0); c00 = _mm256_fmadd_ps(x, b0, c00); c01 = _mm256_fmadd_ps(x, b1, c01); \
        x = _mm256_broadcast_ss(A + 1); c10 = _mm256_fmadd_ps(x, b0, c10); c11 = _mm256_fmadd_ps(x, b1, c11); \
        x = _mm256_broadcast_ss(A + 2); c20 = _mm256_fmadd_ps(x, b0, c20); c21 = _mm256_fmadd_ps(x, b1, c21); \
        x = _mm256_broadcast_ss(A + 3); c30 = _mm256_fmadd_ps(x, b0, c30); c31 = _mm256_fmadd_ps(x, b1, c31); \
        x = _mm256_broadcast_ss(A + 4); c40 = _mm256_fmadd_ps(x, b0, c40); c41 = _mm256_fmadd_ps(x, b1, c41); \
        x = _mm256_broadcast_ss(A + 5); c50 = _mm256_fmadd_ps(x, b0, c50); c51 = _mm256_fmadd_ps(x, b1, c51); \
    }
#define DECL                                                                               \
    __m256 c00 = _mm256_setzero_ps(), c01 = c00, c10 = c00, c11 = c00, c20 = c00, c21 = c00, \
           c30 = c00, c31 = c00, c40 = c00, c41 = c00, c50 = c00, c51 = c00;
#define OUT(c)                                                                             \
    _mm256_storeu_ps(c, c00); _mm256_storeu_ps(c + 8, c01); _mm256_storeu_ps(c + 16, c10);  \
    _mm256_storeu_ps(c + 24, c11); _mm256_storeu_ps(c + 32, c20); _mm256_storeu_ps(c + 40, c21); \
    _mm256_storeu_ps(c + 48, c30); _mm256_storeu_ps(c + 56, c31); _mm256_storeu_ps(c + 64, c40); \
    _mm256_storeu_ps(c + 72, c41); _mm256_storeu_ps(c + 80, c50); _mm256_storeu_ps(c + 88, c51);

__attribute__((noinline)) static void packed1(int kc, const float *a, const float *b, float *c) {
    DECL
    for (int p = 0; p < kc; p++) { STEP(a, b); a += 6; b += 16; }
    OUT(c)
}
__attribute__((noinline)) static void packed4(int kc, const float *a, const float *b, float *c) {
    DECL
    for (int p = 0; p + 4 <= kc; p += 4) {
        STEP(a, b); STEP(a + 6, b + 16); STEP(a + 12, b + 32); STEP(a + 18, b + 48);
        a += 24; b += 64;
    }
    OUT(c)
}
__attribute__((noinline)) static void offs4(int kc, const float *a, const float *b, const long *o, float *c) {
    DECL
    for (int p = 0; p + 4 <= kc; p += 4) {
        STEP(a, b + o[p]); STEP(a + 6, b + o[p + 1]); STEP(a + 12, b + o[p + 2]); STEP(a + 18, b + o[p + 3]);
        a += 24;
    }
    OUT(c)
}
__attribute__((noinline)) static float peak(long n) {
    __m256 v[12], m = _mm256_set1_ps(0.9999f), k = _mm256_set1_ps(1e-4f);
    for (int i = 0; i < 12; i++) v[i] = _mm256_set1_ps(i * 1e-3f);
    for (long i = 0; i < n; i++)
        for (int j = 0; j < 12; j++) v[j] = _mm256_fmadd_ps(v[j], m, k);
    float r = 0;
    for (int i = 0; i < 12; i++) r += v[i][0];
    return r;
}

int main(int argc, char **argv) {
    if (argc != 4) {
        fprintf(stderr, "usage: %s KC PANELS STRIDE\n", argv[0]);
        return 2;
    }
    int kc = atoi(argv[1]) / 4 * 4, np = atoi(argv[2]);
    long st = atol(argv[3]);
    if (kc < 4 || np < 1 || st < 16) {
        fprintf(stderr, "KC >= 4, PANELS >= 1, STRIDE >= 16\n");
        return 2;
    }
    float *a = aligned_alloc(64, ((4L * 6 * kc * np + 63) / 64) * 64);
    float *b = aligned_alloc(64, ((4L * (st * kc + 16) + 63) / 64) * 64);
    float *c = aligned_alloc(64, 4L * 96 * np);
    long *o = malloc(sizeof(long) * kc);
    for (long i = 0; i < 6L * kc * np; i++) a[i] = 1e-3f;
    for (long i = 0; i < st * kc + 16; i++) b[i] = 1e-3f;
    for (int p = 0; p < kc; p++) o[p] = st * p;
    long n = 3000000000L / ((long)kc * 192 * np) + 1;
    double flop = (double)n * np * kc * 192, t0, t1;
    for (int pass = 0; pass < 2; pass++) {
        int show = pass == 1;
        t0 = now(); volatile float r = peak(200000000L); (void)r; t1 = now();
        if (show) printf("bare FMA loop        %6.1f GFLOP/s\n", 200000000.0 * 192 / (t1 - t0) / 1e9);
        t0 = now(); for (long i = 0; i < n; i++) for (int q = 0; q < np; q++) packed1(kc, a + 6L * kc * q, b, c + 96 * q); t1 = now();
        if (show) printf("packed B, 1 step     %6.1f GFLOP/s\n", flop / (t1 - t0) / 1e9);
        t0 = now(); for (long i = 0; i < n; i++) for (int q = 0; q < np; q++) packed4(kc, a + 6L * kc * q, b, c + 96 * q); t1 = now();
        if (show) printf("packed B, 4 steps    %6.1f GFLOP/s\n", flop / (t1 - t0) / 1e9);
        t0 = now(); for (long i = 0; i < n; i++) for (int q = 0; q < np; q++) offs4(kc, a + 6L * kc * q, b, o, c + 96 * q); t1 = now();
        if (show) printf("offset rows, 4 steps %6.1f GFLOP/s (rows %ld floats apart)\n", flop / (t1 - t0) / 1e9, st);
    }
    return 0;
}
