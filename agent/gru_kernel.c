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
 *          skipped: their outputs, saved gates and input gradients are zeros (NULL: all L steps)
 * Forward per step:  gh = b + W h;  r = sig(gi_r + gh_r);  z = sig(gi_z + gh_z);
 *                    n = tanh(gi_n + r gh_n);  h = n + z (h - n).
 * Backward, for the first K stacks, given dL/d out: dgi (K, B, L, G), dW (K, G, D), db (K, G).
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
static inline __attribute__((always_inline))                                                         \
int forward_##SUFFIX(int S, int B, int L, const int D, const T *gi, const T *w, const T *bias,       \
                     T *out, T *gates, int K, const int32_t *len) {                                  \
    const int G = 3 * D;                                                                             \
    T *wt = (T *)malloc(sizeof(T) * (size_t)D * G);  /* W^T of one stack: (D, G) */                  \
    T *gh = (T *)malloc(sizeof(T) * (size_t)B * G);  /* (B, G) */                                    \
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
                if (len && t >= len[b]) continue;  /* past the row's end: see the loop below */      \
                T *ghb = gh + (size_t)b * G;                                                         \
                const T *restrict hb = h + (size_t)b * D;                                            \
                for (int k = 0; k < G; ++k) ghb[k] = bs[k];                                          \
                for (int j = 0; j < D; ++j) {                                                        \
                    const T hj = hb[j];                                                              \
                    const T *restrict wr = wt + (size_t)j * G;                                       \
                    for (int k = 0; k < G; ++k) ghb[k] += wr[k] * hj;                                \
                }                                                                                    \
            }                                                                                        \
            for (int b = 0; b < B; ++b) {                                                            \
                const size_t row = ((size_t)s * B + b) * L + t;                                      \
                const T *restrict g = gi + row * G;                                                  \
                const T *restrict ghb = gh + (size_t)b * G;                                          \
                T *restrict hb = h + (size_t)b * D;                                                  \
                T *restrict o = out + row * D;                                                       \
                T *restrict sv = s < K ? gates + row * 4 * D : NULL; /* unswitched by -O3 */         \
                if (len && t >= len[b]) {                                                            \
                    memset(o, 0, sizeof(T) * (size_t)D);                                             \
                    if (sv) memset(sv, 0, sizeof(T) * (size_t)4 * D);                                \
                    continue;                                                                        \
                }                                                                                    \
                for (int j = 0; j < D; ++j) {                                                        \
                    const T r = sig_##SUFFIX(g[j] + ghb[j]);                                         \
                    const T z = sig_##SUFFIX(g[D + j] + ghb[D + j]);                                 \
                    const T ghn = ghb[2 * D + j];                                                    \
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
static inline __attribute__((always_inline))                                                         \
int backward_##SUFFIX(int K, int B, int L, const int D, const T *grad_out, const T *out,             \
                      const T *gates, const T *w, T *dgi, T *dw, T *db, const int32_t *len) {        \
    const int G = 3 * D;                                                                             \
    T *dh = (T *)malloc(sizeof(T) * (size_t)D);                                                      \
    T *dgh = (T *)malloc(sizeof(T) * (size_t)G);                                                     \
    T *nxt = (T *)malloc(sizeof(T) * (size_t)D);                                                     \
    T *zero = (T *)calloc((size_t)D, sizeof(T));                                                     \
    if (!dh || !dgh || !nxt || !zero) { free(dh); free(dgh); free(nxt); free(zero); return 1; }      \
    memset(dw, 0, sizeof(T) * (size_t)K * G * D);                                                    \
    memset(db, 0, sizeof(T) * (size_t)K * G);                                                        \
    for (int s = 0; s < K; ++s) {                                                                    \
        const T *ws = w + (size_t)s * G * D;                                                         \
        T *dws = dw + (size_t)s * G * D;                                                             \
        T *dbs = db + (size_t)s * G;                                                                 \
        for (int b = 0; b < B; ++b) {                                                                \
            memset(dh, 0, sizeof(T) * D);                                                            \
            const int lb = len ? len[b] : L;                                                         \
            for (int t = lb; t < L; ++t)  /* past the row's end: nothing flows back */               \
                memset(dgi + (((size_t)s * B + b) * L + t) * G, 0, sizeof(T) * (size_t)G);           \
            for (int t = lb - 1; t >= 0; --t) {                                                      \
                const size_t row = ((size_t)s * B + b) * L + t;                                      \
                const T *restrict go = grad_out + row * D;                                           \
                const T *restrict sv = gates + row * 4 * D;                                          \
                const T *restrict hp = t > 0 ? out + (row - 1) * D : zero;                           \
                T *restrict dg = dgi + row * G;                                                      \
                for (int j = 0; j < D; ++j) {                                                        \
                    const T d = dh[j] + go[j];                                                       \
                    const T r = sv[j], z = sv[D + j], n = sv[2 * D + j], ghn = sv[3 * D + j];        \
                    const T dpn = d * ((T)1 - z) * ((T)1 - n * n);                                   \
                    const T dpz = d * (hp[j] - n) * z * ((T)1 - z);                                  \
                    const T dpr = dpn * ghn * r * ((T)1 - r);                                        \
                    dg[j] = dpr; dg[D + j] = dpz; dg[2 * D + j] = dpn;                               \
                    dgh[j] = dpr; dgh[D + j] = dpz; dgh[2 * D + j] = dpn * r;                        \
                    nxt[j] = d * z;                                                                  \
                }                                                                                    \
                for (int k = 0; k < G; ++k) {                                                        \
                    const T gk = dgh[k];                                                             \
                    const T *restrict wr = ws + (size_t)k * D;                                       \
                    T *restrict dwr = dws + (size_t)k * D;                                           \
                    for (int j = 0; j < D; ++j) { nxt[j] += wr[j] * gk; dwr[j] += gk * hp[j]; }      \
                    dbs[k] += gk;                                                                    \
                }                                                                                    \
                memcpy(dh, nxt, sizeof(T) * D);                                                      \
            }                                                                                        \
        }                                                                                            \
    }                                                                                                \
    free(dh); free(dgh); free(nxt); free(zero);                                                      \
    return 0;                                                                                        \
}                                                                                                    \
                                                                                                     \
/* D = 32 (the agent's embedding size) gets its own copy with the size known at compile time */      \
int gru_forward_##SUFFIX(int S, int B, int L, int D, const T *gi, const T *w, const T *bias,         \
                         T *out, T *gates, int K, const int32_t *len) {                              \
    if (D == 32) return forward_##SUFFIX(S, B, L, 32, gi, w, bias, out, gates, K, len);              \
    return forward_##SUFFIX(S, B, L, D, gi, w, bias, out, gates, K, len);                            \
}                                                                                                    \
int gru_backward_##SUFFIX(int K, int B, int L, int D, const T *grad_out, const T *out,               \
                          const T *gates, const T *w, T *dgi, T *dw, T *db, const int32_t *len) {    \
    if (D == 32) return backward_##SUFFIX(K, B, L, 32, grad_out, out, gates, w, dgi, dw, db, len);   \
    return backward_##SUFFIX(K, B, L, D, grad_out, out, gates, w, dgi, dw, db, len);                 \
}

DEFINE_GRU(float, f32)
DEFINE_GRU(double, f64)
