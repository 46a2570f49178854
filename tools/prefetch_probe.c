/* The read pattern of a layer's first pass over its input, with and without a software
 * prefetch of the next run: session 36's probe (docs/benchmark-history.md).
 *
 *   gcc -O2 -mavx2 -o /tmp/prefetch_probe tools/prefetch_probe.c
 *   /tmp/prefetch_probe MB HINT RUN STRIDE FLUSH_MB
 *
 * Reads MB megabytes as runs of RUN floats, STRIDE floats apart (a band's rows of each
 * channel plane: RUN 960, STRIDE 6400 for 64->64 on 80x80), after writing FLUSH_MB megabytes
 * of other memory (16: the data just out of this VM's share of L3; 256: from DRAM; 0: the
 * data stays where the previous round left it). HINT: 0 none, 1 `prefetcht0`, 2 `prefetcht1`
 * of the next run while the current one is read. RUN == STRIDE reads sequentially. Prints
 * five rounds' GB/s. */
#include <immintrin.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
    if (argc != 6) {
        fprintf(stderr, "usage: %s MB HINT RUN STRIDE FLUSH_MB\n", argv[0]);
        return 2;
    }
    size_t n = (size_t)atol(argv[1]) << 18; /* floats */
    int hint = atoi(argv[2]);
    size_t run = (size_t)atol(argv[3]), stride = (size_t)atol(argv[4]);
    size_t flush_bytes = (size_t)atol(argv[5]) << 20;
    if (n == 0 || run == 0 || run % 32 || stride < run || n < stride || hint < 0 || hint > 2) {
        fprintf(stderr, "need MB > 0, HINT 0-2, RUN a multiple of 32, STRIDE >= RUN, MB >= STRIDE\n");
        return 2;
    }
    float *a = aligned_alloc(64, n * 4);
    char *flush = flush_bytes ? aligned_alloc(64, flush_bytes) : NULL;
    if (!a || (flush_bytes && !flush)) {
        fprintf(stderr, "out of memory\n");
        return 1;
    }
    memset(a, 0, n * 4);
    size_t runs = n / stride;
    for (int rep = 0; rep < 5; rep++) {
        if (flush) memset(flush, rep, flush_bytes);
        double t0 = now();
        /* Four sums, so that the adds' latency does not bound the reads. */
        __m256 s0 = _mm256_setzero_ps(), s1 = s0, s2 = s0, s3 = s0;
        for (size_t base = 0; base + run <= stride; base += run) {
            for (size_t c = 0; c < runs; c++) {
                const float *p = a + c * stride + base;
                if (hint && c + 1 < runs) {
                    for (size_t o = 0; o < run; o += 16) {
                        if (hint == 1) _mm_prefetch((const char *)(p + stride + o), _MM_HINT_T0);
                        else _mm_prefetch((const char *)(p + stride + o), _MM_HINT_T1);
                    }
                }
                for (size_t o = 0; o < run; o += 32) {
                    s0 = _mm256_add_ps(s0, _mm256_loadu_ps(p + o));
                    s1 = _mm256_add_ps(s1, _mm256_loadu_ps(p + o + 8));
                    s2 = _mm256_add_ps(s2, _mm256_loadu_ps(p + o + 16));
                    s3 = _mm256_add_ps(s3, _mm256_loadu_ps(p + o + 24));
                }
            }
        }
        double t = now() - t0;
        float r[8];
        _mm256_storeu_ps(r, _mm256_add_ps(_mm256_add_ps(s0, s1), _mm256_add_ps(s2, s3)));
        size_t read = runs * (stride / run) * run * 4;
        printf("hint %d: %.3f ms, %.1f GB/s (checksum %g)\n", hint, t * 1e3, read / t / 1e9, r[0]);
    }
    return 0;
}
