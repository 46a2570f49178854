/* A C model of the AVX2 SiLU epilogue, to compare formulations of e^-x and the division in a
 * minute (docs/benchmark-history.md, session 12; `exp_neg` in src/nn/kernels/x86_64/avx2.rs). Not part of the
 * build.
 *
 *   gcc -O3 -mavx2 -mfma tools/avx2_silu_model.c -o /tmp/silumodel -lm && /tmp/silumodel
 *
 * Prints, per variant, ns per 8-float vector (1 thread, best of 20 passes over 2048 floats
 * in L1, read from one array and written to another so no value decays to a subnormal) and
 * the largest relative error against double precision on x in [-10, 9.9]:
 * - "round": the shared `exp_neg_parts` path (vroundps, two-part log2 e, vcvtps2dq), then
 *   x / (1 + e^-x) with vdivps (the AVX2 kernel before session 12);
 * - "rcp": the same e^-x, the division as vrcpps and one Newton step;
 * - "magic": n rounded by one FMA with 1.5 * 2^23 (its low bits are the exponent), no low part
 *   of log2 e, vdivps (the AVX2 kernel since session 12);
 * - "estrin": "magic" with the polynomial by Estrin's scheme (a shorter dependency chain, one
 *   product more; session 14: 2.45 against 2.39 ns, not taken);
 * - "none": load and store only. */
#include <immintrin.h>
#include <math.h>
#include <stdio.h>
#include <time.h>

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}

#define N 2048
static float in[N] __attribute__((aligned(32)));
static float out[N] __attribute__((aligned(32)));

static inline __m256 poly(__m256 f) {
    __m256 p = _mm256_set1_ps(1.3276733e-3f);
    p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(9.675544e-3f));
    p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(5.5507123e-2f));
    p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(2.402212e-1f));
    p = _mm256_fmadd_ps(p, f, _mm256_set1_ps(6.9314694e-1f));
    return _mm256_fmadd_ps(p, f, _mm256_set1_ps(1.0000001f));
}

/* The same polynomial by Estrin's scheme: (c5 + c4 f) + f^2 (c3 + c2 f) + f^4 (c1 + c0 f),
 * a dependency chain of four operations after f instead of Horner's five, one product more. */
static inline __m256 poly_estrin(__m256 f) {
    __m256 f2 = _mm256_mul_ps(f, f);
    __m256 p01 = _mm256_fmadd_ps(_mm256_set1_ps(1.3276733e-3f), f, _mm256_set1_ps(9.675544e-3f));
    __m256 p23 = _mm256_fmadd_ps(_mm256_set1_ps(5.5507123e-2f), f, _mm256_set1_ps(2.402212e-1f));
    __m256 p45 = _mm256_fmadd_ps(_mm256_set1_ps(6.9314694e-1f), f, _mm256_set1_ps(1.0000001f));
    __m256 f4 = _mm256_mul_ps(f2, f2);
    __m256 q = _mm256_fmadd_ps(p23, f2, p45);
    return _mm256_fmadd_ps(p01, f4, q);
}

static inline __m256 clamp(__m256 x) {
    return _mm256_min_ps(_mm256_max_ps(x, _mm256_set1_ps(-88.f)), _mm256_set1_ps(87.f));
}

static inline __m256 expneg_round(__m256 x) {
    x = clamp(x);
    __m256 nl = _mm256_set1_ps(-1.44269504f);
    __m256 n = _mm256_round_ps(_mm256_mul_ps(x, nl), _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
    __m256 f = _mm256_fmsub_ps(x, nl, n);
    f = _mm256_fmadd_ps(x, _mm256_set1_ps(-1.925963e-8f), f);
    __m256i e = _mm256_slli_epi32(_mm256_cvtps_epi32(n), 23);
    return _mm256_castsi256_ps(_mm256_add_epi32(_mm256_castps_si256(poly(f)), e));
}

/* n rounded by one FMA with 1.5 * 2^23; `p` is the polynomial for 2^f. */
static inline __m256 expneg_magic_with(__m256 x, __m256 (*p)(__m256)) {
    x = clamp(x);
    __m256 nl = _mm256_set1_ps(-1.44269504f), magic = _mm256_set1_ps(12582912.f);
    __m256 nm = _mm256_fmadd_ps(x, nl, magic);
    __m256 f = _mm256_fmsub_ps(x, nl, _mm256_sub_ps(nm, magic));
    __m256i e = _mm256_slli_epi32(_mm256_castps_si256(nm), 23);
    return _mm256_castsi256_ps(_mm256_add_epi32(_mm256_castps_si256(p(f)), e));
}

static inline __m256 expneg_magic(__m256 x) { return expneg_magic_with(x, poly); }


__attribute__((noinline)) static void v_rcp(void) {
    for (int i = 0; i < N; i += 8) {
        __m256 x = _mm256_load_ps(in + i);
        __m256 d = _mm256_add_ps(_mm256_set1_ps(1.f), expneg_round(x));
        __m256 r = _mm256_rcp_ps(d);
        r = _mm256_mul_ps(r, _mm256_fnmadd_ps(d, r, _mm256_set1_ps(2.f)));
        _mm256_store_ps(out + i, _mm256_mul_ps(x, r));
    }
}


static inline __m256 expneg_estrin(__m256 x) { return expneg_magic_with(x, poly_estrin); }

/* SiLU as x / (1 + e^-x) with the given e^-x. */
static inline void silu_with(__m256 (*expneg)(__m256)) {
    for (int i = 0; i < N; i += 8) {
        __m256 x = _mm256_load_ps(in + i);
        _mm256_store_ps(out + i, _mm256_div_ps(x, _mm256_add_ps(_mm256_set1_ps(1.f), expneg(x))));
    }
}

__attribute__((noinline)) static void v_round(void) { silu_with(expneg_round); }
__attribute__((noinline)) static void v_magic(void) { silu_with(expneg_magic); }
__attribute__((noinline)) static void v_estrin(void) { silu_with(expneg_estrin); }

__attribute__((noinline)) static void v_none(void) {
    for (int i = 0; i < N; i += 8)
        _mm256_store_ps(out + i, _mm256_load_ps(in + i));
}

int main(void) {
    const char *name[] = {"round", "rcp", "magic", "estrin", "none"};
    void (*fn[])(void) = {v_round, v_rcp, v_magic, v_estrin, v_none};
    for (int i = 0; i < N; i++) in[i] = (i % 200 - 100) * 0.1f;
    for (int pass = 0; pass < 2; pass++)
        for (int k = 0; k < 5; k++) {
            double best = 1e9;
            for (int r = 0; r < 20; r++) {
                double t = now();
                for (int it = 0; it < 1000; it++) fn[k]();
                t = now() - t;
                if (t < best) best = t;
            }
            double err = 0;
            for (int i = 0; i < N && k < 4; i++) {
                double x = in[i], want = x / (1 + exp(-x));
                double e = fabs(out[i] - want) / (fabs(want) + 1e-30);
                if (e > err) err = e;
            }
            if (pass) printf("%-6s %5.2f ns/vector  max rel err %.2g\n", name[k], best / 1000 / (N / 8) * 1e9, err);
        }
    return 0;
}
