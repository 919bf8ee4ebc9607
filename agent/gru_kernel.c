/* The stacked GRU recurrence of agent/rnn.py as plain loops, for short instructions on a CPU.
 *
 * Built by agent/cgru.py with the system's C compiler into a small shared library and called
 * through ctypes on the tensors' data (contiguous, row-major). No Python or torch runs per time
 * step, which is where the torch version spends its time on batches this small.
 *
 * Layouts (S stacked GRUs, batch B, L steps, hidden size D, G = 3D):
 *   gi     (S, B, L, G)  input projections x W_ih^T + b_ih, gates in nn.GRU's order r, z, n
 *   w      (S, G, D)     W_hh;  bias (S, G) b_hh
 *   out    (S, B, L, D)  h_t
 *   gates  (K, B, L, 4D) r, z, n and gh_n = (W_hh h_{t-1} + b_hh)_n of the first K stacks
 *                        (saved by the forward pass for the backward pass; K may be 0)
 *   len    (B,) int32 or NULL: the steps of each row (its real tokens); the steps after them are
 *          skipped: their outputs, saved gates and gradients are zeros (NULL: all L steps)
 * Forward per step:  gh = b + W h;  r = sig(gi_r + gh_r);  z = sig(gi_z + gh_z);
 *                    n = tanh(gi_n + r gh_n);  h = n + z (h - n).
 * Backward, for the first K stacks, given dL/d out: dgi (K, B, L, G), the gradient of the input
 * projections, and dgh (K, B, L, G), that of gh = W h_{t-1} + b at every step. The weight and
 * bias gradients are sums of dgh over all steps (dW = sum dgh^T h_{t-1}, db = sum dgh): agent/cgru.py
 * takes them as one matrix product, which is much faster than accumulating them step by step.
 *
 * float32 with D = 32 (the agent's embedding size) has its own copy written with the compiler's
 * vector extensions: each row's gh = b + W h is held in 12 vectors of 8 (registers), and the
 * backward's dh W is 4, so a step of a row is a few hundred fused multiply-adds on data in L1.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* exp for float32 that the compiler vectorises (with -fno-trapping-math): x = n ln2 + r with
 * |r| <= ln2/2, a polynomial for e^r, and 2^n put into the exponent bits; relative error about
 * 2e-7. The clamp keeps 2^n a normal float. */
static inline float exp_f32(float x) {
    x = x < -87.0f ? -87.0f : (x > 88.0f ? 88.0f : x);
    const int32_t ni = (int32_t)(x * 1.44269504088896341f + 128.5f) - 128;  /* round(x / ln2) */
    const float n = (float)ni;
    const float r = (x - n * 0.693359375f) + n * 2.12194440e-4f;  /* x - n ln2 in two parts */
    float p = 1.3981999507e-3f;
    p = p * r + 8.3334519073e-3f;
    p = p * r + 4.1665795894e-2f;
    p = p * r + 1.6666665459e-1f;
    p = p * r + 5.0000001201e-1f;
    p = p * r * r + r + 1.0f;
    union { int32_t i; float f; } scale;
    scale.i = (ni + 127) << 23;
    return p * scale.f;
}
static inline float sig_f32(float x) { return 1.0f / (1.0f + exp_f32(-x)); }
static inline float tanh_f32(float x) { return 2.0f / (1.0f + exp_f32(-2.0f * x)) - 1.0f; }
static inline double sig_f64(double x) { return 1.0 / (1.0 + exp(-x)); }
static inline double tanh_f64(double x) { return tanh(x); }

#define DEFINE_GRU(T, SUFFIX)                                                                        \
static int forward_##SUFFIX(int S, int B, int L, const int D, const T *gi, const T *w, const T *bias, \
                            T *out, T *gates, int K, const int32_t *len) {                           \
    const int G = 3 * D;                                                                             \
    T *wt = (T *)malloc(sizeof(T) * (size_t)D * G);  /* W^T of one stack: (D, G) */                  \
    T *gh = (T *)malloc(sizeof(T) * (size_t)G);      /* one row's gh */                              \
    T *h = (T *)calloc((size_t)B * D, sizeof(T));    /* (B, D) */                                    \
    if (!wt || !gh || !h) { free(wt); free(gh); free(h); return 1; }                                 \
    for (int s = 0; s < S; ++s) {                                                                    \
        const T *ws = w + (size_t)s * G * D;                                                         \
        for (int k = 0; k < G; ++k)                                                                  \
            for (int j = 0; j < D; ++j) wt[(size_t)j * G + k] = ws[(size_t)k * D + j];               \
        const T *bs = bias + (size_t)s * G;                                                          \
        memset(h, 0, sizeof(T) * (size_t)B * D);                                                     \
        for (int t = 0; t < L; ++t) {                                                                \
            for (int b = 0; b < B; ++b) {                                                            \
                const size_t row = ((size_t)s * B + b) * L + t;                                      \
                T *restrict o = out + row * D;                                                       \
                T *restrict sv = s < K ? gates + row * 4 * D : NULL;                                 \
                if (len && t >= len[b]) {  /* past the row's end */                                  \
                    memset(o, 0, sizeof(T) * (size_t)D);                                             \
                    if (sv) memset(sv, 0, sizeof(T) * (size_t)4 * D);                                \
                    continue;                                                                        \
                }                                                                                    \
                T *restrict hb = h + (size_t)b * D;                                                  \
                for (int k = 0; k < G; ++k) gh[k] = bs[k];                                           \
                for (int j = 0; j < D; ++j) {                                                        \
                    const T hj = hb[j];                                                              \
                    const T *restrict wr = wt + (size_t)j * G;                                       \
                    for (int k = 0; k < G; ++k) gh[k] += wr[k] * hj;                                 \
                }                                                                                    \
                const T *restrict g = gi + row * G;                                                  \
                for (int j = 0; j < D; ++j) {                                                        \
                    const T r = sig_##SUFFIX(g[j] + gh[j]);                                          \
                    const T z = sig_##SUFFIX(g[D + j] + gh[D + j]);                                  \
                    const T ghn = gh[2 * D + j];                                                     \
                    const T n = tanh_##SUFFIX(g[2 * D + j] + r * ghn);                               \
                    const T hn = n + z * (hb[j] - n);                                                \
                    o[j] = hn; hb[j] = hn;                                                           \
                    if (sv) { sv[j] = r; sv[D + j] = z; sv[2 * D + j] = n; sv[3 * D + j] = ghn; }    \
                }                                                                                    \
            }                                                                                        \
        }                                                                                            \
    }                                                                                                \
    free(wt); free(gh); free(h);                                                                     \
    return 0;                                                                                        \
}                                                                                                    \
                                                                                                     \
static int backward_##SUFFIX(int K, int B, int L, const int D, const T *grad_out, const T *out,      \
                             const T *gates, const T *w, T *dgi, T *dgh, const int32_t *len) {       \
    const int G = 3 * D;                                                                             \
    T *dh = (T *)malloc(sizeof(T) * (size_t)D);                                                      \
    T *nxt = (T *)malloc(sizeof(T) * (size_t)D);                                                     \
    T *zero = (T *)calloc((size_t)D, sizeof(T));                                                     \
    if (!dh || !nxt || !zero) { free(dh); free(nxt); free(zero); return 1; }                         \
    for (int s = 0; s < K; ++s) {                                                                    \
        const T *ws = w + (size_t)s * G * D;                                                         \
        for (int b = 0; b < B; ++b) {                                                                \
            memset(dh, 0, sizeof(T) * D);                                                            \
            const int lb = len ? len[b] : L;                                                         \
            for (int t = lb; t < L; ++t) {  /* past the row's end: nothing flows back */             \
                const size_t row = ((size_t)s * B + b) * L + t;                                      \
                memset(dgi + row * G, 0, sizeof(T) * (size_t)G);                                     \
                memset(dgh + row * G, 0, sizeof(T) * (size_t)G);                                     \
            }                                                                                        \
            for (int t = lb - 1; t >= 0; --t) {                                                      \
                const size_t row = ((size_t)s * B + b) * L + t;                                      \
                const T *restrict go = grad_out + row * D;                                           \
                const T *restrict sv = gates + row * 4 * D;                                          \
                const T *restrict hp = t > 0 ? out + (row - 1) * D : zero;                           \
                T *restrict dg = dgi + row * G;                                                      \
                T *restrict dq = dgh + row * G;                                                      \
                for (int j = 0; j < D; ++j) {                                                        \
                    const T d = dh[j] + go[j];                                                       \
                    const T r = sv[j], z = sv[D + j], n = sv[2 * D + j], ghn = sv[3 * D + j];        \
                    const T dpn = d * ((T)1 - z) * ((T)1 - n * n);                                   \
                    const T dpz = d * (hp[j] - n) * z * ((T)1 - z);                                  \
                    const T dpr = dpn * ghn * r * ((T)1 - r);                                        \
                    dg[j] = dpr; dg[D + j] = dpz; dg[2 * D + j] = dpn;                               \
                    dq[j] = dpr; dq[D + j] = dpz; dq[2 * D + j] = dpn * r;                           \
                    nxt[j] = d * z;                                                                  \
                }                                                                                    \
                for (int k = 0; k < G; ++k) {                                                        \
                    const T gk = dq[k];                                                              \
                    const T *restrict wr = ws + (size_t)k * D;                                       \
                    for (int j = 0; j < D; ++j) nxt[j] += wr[j] * gk;                                \
                }                                                                                    \
                memcpy(dh, nxt, sizeof(T) * D);                                                      \
            }                                                                                        \
        }                                                                                            \
    }                                                                                                \
    free(dh); free(nxt); free(zero);                                                                 \
    return 0;                                                                                        \
}

DEFINE_GRU(float, f32)
DEFINE_GRU(double, f64)

/* ---- float32, D = 32: the same maths on vectors of 8 floats held in registers ---- */
typedef float v8 __attribute__((vector_size(32)));
typedef float v8u __attribute__((vector_size(32), aligned(4)));  /* for unaligned loads and stores */
#define LD(p) (*(const v8u *)(p))
#define ST(p, v) (*(v8u *)(p) = (v))

static inline v8 splat(float x) { return (v8){x, x, x, x, x, x, x, x}; }

typedef int32_t i8 __attribute__((vector_size(32)));

static inline v8 clamp_v8(v8 x, float lo, float hi) {  /* (vector ?: is C++ only in GCC) */
    const i8 below = x < splat(lo), above = x > splat(hi);
    i8 bits = (i8)x;
    bits = (bits & ~below) | ((i8)splat(lo) & below);
    bits = (bits & ~above) | ((i8)splat(hi) & above);
    return (v8)bits;
}

static inline v8 exp_v8(v8 x) {  /* exp_f32, lane by lane */
    x = clamp_v8(x, -87.0f, 88.0f);
    const v8 t = x * splat(1.44269504088896341f) + splat(128.5f);
    const i8 ni = __builtin_convertvector(t, i8) - 128;
    const v8 n = __builtin_convertvector(ni, v8);
    const v8 r = (x - n * splat(0.693359375f)) + n * splat(2.12194440e-4f);
    v8 p = splat(1.3981999507e-3f);
    p = p * r + splat(8.3334519073e-3f);
    p = p * r + splat(4.1665795894e-2f);
    p = p * r + splat(1.6666665459e-1f);
    p = p * r + splat(5.0000001201e-1f);
    p = p * r * r + r + splat(1.0f);
    return p * (v8)((ni + 127) << 23);
}
static inline v8 sig_v8(v8 x) { return splat(1.0f) / (splat(1.0f) + exp_v8(-x)); }
static inline v8 tanh_v8(v8 x) { return splat(2.0f) / (splat(1.0f) + exp_v8(splat(-2.0f) * x)) - splat(1.0f); }

static int forward_f32_d32(int S, int B, int L, const float *gi, const float *w, const float *bias,
                           float *out, float *gates, int K, const int32_t *len) {
    enum { D = 32, G = 96, V = 4 };  /* V: vectors per D */
    float *wt = (float *)malloc(sizeof(float) * D * G);  /* W^T of one stack: (D, G) */
    float *h = (float *)calloc((size_t)B * D, sizeof(float));
    if (!wt || !h) { free(wt); free(h); return 1; }
    for (int s = 0; s < S; ++s) {
        const float *ws = w + (size_t)s * G * D;
        for (int k = 0; k < G; ++k)
            for (int j = 0; j < D; ++j) wt[j * G + k] = ws[k * D + j];
        const float *bs = bias + (size_t)s * G;
        memset(h, 0, sizeof(float) * (size_t)B * D);
        for (int t = 0; t < L; ++t) {
            for (int b = 0; b < B; ++b) {
                const size_t row = ((size_t)s * B + b) * L + t;
                float *o = out + row * D;
                float *sv = s < K ? gates + row * 4 * D : NULL;
                if (len && t >= len[b]) {
                    memset(o, 0, sizeof(float) * D);
                    if (sv) memset(sv, 0, sizeof(float) * 4 * D);
                    continue;
                }
                float *hb = h + (size_t)b * D;
                v8 acc[3 * V];
#pragma GCC unroll 12
                for (int m = 0; m < 3 * V; ++m) acc[m] = LD(bs + 8 * m);
                for (int j = 0; j < D; ++j) {
                    const v8 hj = splat(hb[j]);
                    const float *wr = wt + j * G;
#pragma GCC unroll 12
                    for (int m = 0; m < 3 * V; ++m) acc[m] += LD(wr + 8 * m) * hj;
                }
                const float *g = gi + row * G;
#pragma GCC unroll 4
                for (int m = 0; m < V; ++m) {
                    const v8 r = sig_v8(LD(g + 8 * m) + acc[m]);
                    const v8 z = sig_v8(LD(g + D + 8 * m) + acc[V + m]);
                    const v8 ghn = acc[2 * V + m];
                    const v8 n = tanh_v8(LD(g + 2 * D + 8 * m) + r * ghn);
                    const v8 hn = n + z * (LD(hb + 8 * m) - n);
                    ST(o + 8 * m, hn);
                    ST(hb + 8 * m, hn);
                    if (sv) {
                        ST(sv + 8 * m, r); ST(sv + D + 8 * m, z);
                        ST(sv + 2 * D + 8 * m, n); ST(sv + 3 * D + 8 * m, ghn);
                    }
                }
            }
        }
    }
    free(wt); free(h);
    return 0;
}

static int backward_f32_d32(int K, int B, int L, const float *grad_out, const float *out,
                            const float *gates, const float *w, float *dgi, float *dgh, const int32_t *len) {
    enum { D = 32, G = 96, V = 4 };
    for (int s = 0; s < K; ++s) {
        const float *ws = w + (size_t)s * G * D;
        for (int b = 0; b < B; ++b) {
            const int lb = len ? len[b] : L;
            for (int t = lb; t < L; ++t) {
                const size_t row = ((size_t)s * B + b) * L + t;
                memset(dgi + row * G, 0, sizeof(float) * G);
                memset(dgh + row * G, 0, sizeof(float) * G);
            }
            v8 dh[V];
#pragma GCC unroll 4
            for (int m = 0; m < V; ++m) dh[m] = splat(0.0f);
            for (int t = lb - 1; t >= 0; --t) {
                const size_t row = ((size_t)s * B + b) * L + t;
                const float *go = grad_out + row * D;
                const float *sv = gates + row * 4 * D;
                float *dg = dgi + row * G;
                float *dq = dgh + row * G;
                v8 nxt[V];
#pragma GCC unroll 4
                for (int m = 0; m < V; ++m) {
                    const v8 one = splat(1.0f);
                    const v8 d = dh[m] + LD(go + 8 * m);
                    const v8 r = LD(sv + 8 * m), z = LD(sv + D + 8 * m);
                    const v8 n = LD(sv + 2 * D + 8 * m), ghn = LD(sv + 3 * D + 8 * m);
                    const v8 hp = t > 0 ? LD(out + (row - 1) * D + 8 * m) : splat(0.0f);
                    const v8 dpn = d * (one - z) * (one - n * n);
                    const v8 dpz = d * (hp - n) * z * (one - z);
                    const v8 dpr = dpn * ghn * r * (one - r);
                    ST(dg + 8 * m, dpr); ST(dg + D + 8 * m, dpz); ST(dg + 2 * D + 8 * m, dpn);
                    ST(dq + 8 * m, dpr); ST(dq + D + 8 * m, dpz); ST(dq + 2 * D + 8 * m, dpn * r);
                    nxt[m] = d * z;
                }
                for (int k = 0; k < G; ++k) {  /* dh_{t-1} = d z + dgh W */
                    const v8 gk = splat(dq[k]);
                    const float *wr = ws + k * D;
#pragma GCC unroll 4
                    for (int m = 0; m < V; ++m) nxt[m] += LD(wr + 8 * m) * gk;
                }
#pragma GCC unroll 4
                for (int m = 0; m < V; ++m) dh[m] = nxt[m];
            }
        }
    }
    return 0;
}

int gru_forward_f32(int S, int B, int L, int D, const float *gi, const float *w, const float *bias,
                    float *out, float *gates, int K, const int32_t *len) {
    if (D == 32) return forward_f32_d32(S, B, L, gi, w, bias, out, gates, K, len);
    return forward_f32(S, B, L, D, gi, w, bias, out, gates, K, len);
}
int gru_backward_f32(int K, int B, int L, int D, const float *grad_out, const float *out,
                     const float *gates, const float *w, float *dgi, float *dgh, const int32_t *len) {
    if (D == 32) return backward_f32_d32(K, B, L, grad_out, out, gates, w, dgi, dgh, len);
    return backward_f32(K, B, L, D, grad_out, out, gates, w, dgi, dgh, len);
}
int gru_forward_f64(int S, int B, int L, int D, const double *gi, const double *w, const double *bias,
                    double *out, double *gates, int K, const int32_t *len) {
    return forward_f64(S, B, L, D, gi, w, bias, out, gates, K, len);
}
int gru_backward_f64(int K, int B, int L, int D, const double *grad_out, const double *out,
                     const double *gates, const double *w, double *dgi, double *dgh, const int32_t *len) {
    return backward_f64(K, B, L, D, grad_out, out, gates, w, dgi, dgh, len);
}
