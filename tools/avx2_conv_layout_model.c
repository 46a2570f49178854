/* A C model of a 3x3 stride-2 convolution's GEMM stage in two input layouts, to compare
 * before building a kernel (docs/benchmark-history.md, session 11; DEVELOPERS.md). Not part of the build.
 *
 *   gcc -O3 -mavx2 -mfma tools/avx2_conv_layout_model.c -o /tmp/clmodel
 *   /tmp/clmodel C_IN C_OUT OW OH [KC]     e.g. 16 32 160 160, 32 64 80 80, 64 128 40 40 288
 *
 * Prints GFLOP/s (1 thread, three passes each) of:
 * - "current": the offset-row 6x16 kernel as `micro_rows` runs it (6 output channels
 *   broadcast from packed weights, 16 output pixels as two vectors loaded from the phase
 *   plane row of each tap; K in KC blocks);
 * - "pixel-major": 6 output pixels x 16 output channels, the weights as the vector operand
 *   (`[taps][C_IN][16]`, contiguous) and the input broadcast from phase planes stored
 *   pixel-major (each pixel's C_IN channels contiguous), so neighbouring K steps read the
 *   same cache lines (output-channel groups outer, or pixels outer).
 * Only the multiply-adds: no epilogue, no transposed store, no layout pass. Session 11 on the
 * AMD EPYC Zen 3 VM, best of three passes: 16->32 69.8 vs 91.9, 32->64 81.5 vs 90.9,
 * 64->128 76.2 vs 86.5, 128->256 on 20x20 88.0 vs 88.9. The kernel built from it (branch
 * exp/pixel-major-conv) did not keep that margin in the real layers (docs/benchmark-history.md, DEVELOPERS.md). */
#include <immintrin.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
static double now(void){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return t.tv_sec+t.tv_nsec*1e-9;}
#define DECL __m256 c00 = _mm256_setzero_ps(), c01 = c00, c10 = c00, c11 = c00, c20 = c00, c21 = c00, c30 = c00, c31 = c00, c40 = c00, c41 = c00, c50 = c00, c51 = c00;
#define OUT(c) _mm256_storeu_ps(c, c00); _mm256_storeu_ps(c + 8, c01); _mm256_storeu_ps(c + 16, c10); \
 _mm256_storeu_ps(c + 24, c11); _mm256_storeu_ps(c + 32, c20); _mm256_storeu_ps(c + 40, c21); \
 _mm256_storeu_ps(c + 48, c30); _mm256_storeu_ps(c + 56, c31); _mm256_storeu_ps(c + 64, c40); \
 _mm256_storeu_ps(c + 72, c41); _mm256_storeu_ps(c + 80, c50); _mm256_storeu_ps(c + 88, c51);
#define STEP(A, BP) { __m256 b0 = _mm256_loadu_ps(BP), b1 = _mm256_loadu_ps((BP) + 8), x; \
 x = _mm256_broadcast_ss(A + 0); c00 = _mm256_fmadd_ps(x, b0, c00); c01 = _mm256_fmadd_ps(x, b1, c01); \
 x = _mm256_broadcast_ss(A + 1); c10 = _mm256_fmadd_ps(x, b0, c10); c11 = _mm256_fmadd_ps(x, b1, c11); \
 x = _mm256_broadcast_ss(A + 2); c20 = _mm256_fmadd_ps(x, b0, c20); c21 = _mm256_fmadd_ps(x, b1, c21); \
 x = _mm256_broadcast_ss(A + 3); c30 = _mm256_fmadd_ps(x, b0, c30); c31 = _mm256_fmadd_ps(x, b1, c31); \
 x = _mm256_broadcast_ss(A + 4); c40 = _mm256_fmadd_ps(x, b0, c40); c41 = _mm256_fmadd_ps(x, b1, c41); \
 x = _mm256_broadcast_ss(A + 5); c50 = _mm256_fmadd_ps(x, b0, c50); c51 = _mm256_fmadd_ps(x, b1, c51); }
__attribute__((noinline)) static void offs4(int kc, const float *a, const float *b, const long *o, float *c) {
  DECL for (int p = 0; p + 4 <= kc; p += 4) { STEP(a, b + o[p]); STEP(a + 6, b + o[p + 1]); STEP(a + 12, b + o[p + 2]); STEP(a + 18, b + o[p + 3]); a += 24; } OUT(c) }
/* pixel-major: broadcasts at b + tap(t) + c + i*S (S = C floats between pixels), weights [K][16] contiguous.
   K loop: taps t (offset table of 9), channels c contiguous */
#define STEPN(BP, W) { __m256 b0 = _mm256_load_ps(W), b1 = _mm256_load_ps((W) + 8), x; \
 x = _mm256_broadcast_ss(BP); c00 = _mm256_fmadd_ps(x, b0, c00); c01 = _mm256_fmadd_ps(x, b1, c01); \
 x = _mm256_broadcast_ss(BP + S); c10 = _mm256_fmadd_ps(x, b0, c10); c11 = _mm256_fmadd_ps(x, b1, c11); \
 x = _mm256_broadcast_ss(BP + 2*S); c20 = _mm256_fmadd_ps(x, b0, c20); c21 = _mm256_fmadd_ps(x, b1, c21); \
 x = _mm256_broadcast_ss(BP + 3*S); c30 = _mm256_fmadd_ps(x, b0, c30); c31 = _mm256_fmadd_ps(x, b1, c31); \
 x = _mm256_broadcast_ss(BP + 4*S); c40 = _mm256_fmadd_ps(x, b0, c40); c41 = _mm256_fmadd_ps(x, b1, c41); \
 x = _mm256_broadcast_ss(BP + 5*S); c50 = _mm256_fmadd_ps(x, b0, c50); c51 = _mm256_fmadd_ps(x, b1, c51); }
__attribute__((noinline)) static void nhwc(int C, long S, const float *w, const float *b, const long *tap, float *c) {
  DECL
  for (int t = 0; t < 9; t++) { const float *bp = b + tap[t];
    for (int ch = 0; ch + 4 <= C; ch += 4) { STEPN(bp + ch, w); STEPN(bp + ch + 1, w + 16); STEPN(bp + ch + 2, w + 32); STEPN(bp + ch + 3, w + 48); w += 64; } }
  OUT(c) }
int main(int argc, char **argv) {
  if (argc < 5 || atoi(argv[1]) < 4 || atoi(argv[1]) % 4 || atoi(argv[2]) < 16 || atoi(argv[2]) % 16 ||
      atoi(argv[3]) < 16 || atoi(argv[4]) < 1) {
    fprintf(stderr, "usage: %s C_IN C_OUT OW OH [KC]  (C_IN a multiple of 4, C_OUT of 16, OW >= 16)\n", argv[0]);
    return 2;
  }
  int C = atoi(argv[1]), M = atoi(argv[2]), W = atoi(argv[3]), H = atoi(argv[4]);
  int K = 9 * C; int pw = W + 1, ph = H + 1; long plane = (long)pw * ph;
  float *in = aligned_alloc(64, 4L * (4 * C * plane + 64)); for (long i = 0; i < 4L * C * plane + 64; i++) in[i] = 1e-3f;
  long *o = malloc(8L * K);
  for (int c = 0; c < C; c++) for (int ky = 0; ky < 3; ky++) for (int kx = 0; kx < 3; kx++) {
    int p = c * 9 + ky * 3 + kx; o[p] = ((long)c * 4 + (ky % 2) * 2 + (kx % 2)) * plane + (ky / 2) * pw + kx / 2; }
  /* pixel-major phase planes: [py][px][qy][qx][C] */
  long tap[9]; for (int ky = 0; ky < 3; ky++) for (int kx = 0; kx < 3; kx++)
    tap[ky*3+kx] = (((long)(ky % 2) * 2 + (kx % 2)) * plane + (ky / 2) * pw + kx / 2) * C;
  int Mp = (M + 5) / 6 * 6;
  float *a = aligned_alloc(64, 4L * Mp * K + 64); for (long i = 0; i < (long)Mp * K; i++) a[i] = 1e-3f;
  float *c = aligned_alloc(64, 4L * 96 * 1024);
  double flop = 2.0 * M * K * W * H; double t0, t1;
  int KC = argc > 5 ? atoi(argv[5]) : K; KC = KC / 4 * 4;
  if (KC < 4) { fprintf(stderr, "KC >= 4\n"); return 2; }
  for (int pass = 0; pass < 3; pass++) {
    t0 = now();
    for (int rep = 0; rep < 5; rep++) for (int y = 0; y < H; y++) for (int k0 = 0; k0 < K; k0 += KC) { int kc = K - k0 < KC ? K - k0 : KC; kc = kc/4*4; for (int x = 0; x + 16 <= W; x += 16)
      for (int q = 0; q < Mp / 6; q++) offs4(kc, a + 6L * K * q + 6L * k0, in + (long)y * pw + x, o + k0, c + 96 * (q & 1023)); }
    t1 = now(); printf("current kc%d          %6.1f GFLOP/s (useful)\n", KC, 5 * flop / (t1 - t0) / 1e9 * (W / 16 * 16) / W);
    t0 = now();
    for (int rep = 0; rep < 5; rep++) for (int y = 0; y < H; y++) for (int g = 0; g < M / 16; g++) for (int x = 0; x + 6 <= W; x += 6)
      nhwc(C, C, a + 16L * K * g, in + ((long)y * pw + x) * C, tap, c + 96 * ((x/6) & 1023));
    t1 = now(); printf("pixel-major 6px x 16oc %6.1f GFLOP/s\n", 5 * flop / (t1 - t0) / 1e9 * (W / 6 * 6) / W);
    t0 = now();
    for (int rep = 0; rep < 5; rep++) for (int y = 0; y < H; y++) for (int x = 0; x + 6 <= W; x += 6) for (int g = 0; g < M / 16; g++)
      nhwc(C, C, a + 16L * K * g, in + ((long)y * pw + x) * C, tap, c + 96 * (g & 1023));
    t1 = now(); printf("pixel-major px-outer   %6.1f GFLOP/s\n", 5 * flop / (t1 - t0) / 1e9 * (W / 6 * 6) / W);
  }
}
