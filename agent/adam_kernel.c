/* One Adam step of a float32 weight from a bfloat16 gradient, writing the weight's new bfloat16
 * copy as it goes: the optimiser step of the image encoder's projection (1.6 M of the network's
 * 2 M parameters) in the learner's bfloat16 updates, in one pass over memory.
 *
 * Built by agent/cadam.py with the system's C compiler into a small shared library and called
 * through ctypes on the tensors' data (contiguous). Without it, the same step is three passes in
 * torch: the gradient converted to float32, torch's fused Adam, and the new weight cast back to
 * bfloat16 for the next update's forward passes.
 *
 * The maths is torch's fused Adam (no weight decay, no amsgrad), per element:
 *   g = grad * inv_scale                       (inv_scale: 1 / the gradient clip's factor)
 *   m = m + (1 - beta1) (g - m)
 *   v = beta2 v + (1 - beta2) g^2
 *   p = p - step_size m / (sqrt(v) / bc2_sqrt + eps)
 * with step_size = lr / (1 - beta1^t) and bc2_sqrt = sqrt(1 - beta2^t), computed by the caller;
 * out = p rounded to the nearest bfloat16 (ties to even), as torch's cast rounds it.
 */
#include <math.h>
#include <pthread.h>
#include <stdint.h>

static inline float bf16_to_f32(uint16_t h) {
    union { uint32_t u; float f; } x;
    x.u = (uint32_t)h << 16;
    return x.f;
}

static inline uint16_t f32_to_bf16(float f) {
    union { uint32_t u; float f; } x;
    x.f = f;
    if ((x.u & 0x7FFFFFFFu) > 0x7F800000u) return (uint16_t)((x.u >> 16) | 0x0040u);  /* NaN stays NaN */
    x.u += 0x7FFFu + ((x.u >> 16) & 1u);
    return (uint16_t)(x.u >> 16);
}

typedef struct {
    long lo, hi;
    float *p, *m, *v;
    const uint16_t *g;
    uint16_t *out;
    float step_size, beta1, beta2, eps, bc2_sqrt, inv_scale;
} adam_job;

static void adam_range(const adam_job *j) {
    const float omb1 = 1.0f - j->beta1, omb2 = 1.0f - j->beta2, beta2 = j->beta2;
    const float step_size = j->step_size, eps = j->eps, bc2_sqrt = j->bc2_sqrt, inv_scale = j->inv_scale;
    float *restrict p = j->p, *restrict m = j->m, *restrict v = j->v;
    const uint16_t *restrict g = j->g;
    uint16_t *restrict out = j->out;
    for (long i = j->lo; i < j->hi; ++i) {
        const float gi = bf16_to_f32(g[i]) * inv_scale;
        const float mi = m[i] + omb1 * (gi - m[i]);
        const float vi = beta2 * v[i] + omb2 * gi * gi;
        m[i] = mi;
        v[i] = vi;
        const float pi = p[i] - step_size * mi / (sqrtf(vi) / bc2_sqrt + eps);
        p[i] = pi;
        out[i] = f32_to_bf16(pi);
    }
}

static void *adam_thread(void *job) {
    adam_range((const adam_job *)job);
    return 0;
}

#define MAX_THREADS 64

/* The step over n elements, split over `threads` threads (the caller's and threads - 1 more).
 * Returns 0, or 1 if a thread could not be started (its share then runs in the caller's). */
int adam_bf16_step(long n, float *p, const uint16_t *g, float *m, float *v, uint16_t *out,
                   float step_size, float beta1, float beta2, float eps, float bc2_sqrt, float inv_scale,
                   int threads) {
    if (threads < 1) threads = 1;
    if (threads > MAX_THREADS) threads = MAX_THREADS;
    if (n < 65536) threads = 1;  /* a thread costs more than a small step */
    adam_job jobs[MAX_THREADS];
    pthread_t ids[MAX_THREADS];
    int started[MAX_THREADS] = {0};
    const long chunk = ((n + threads - 1) / threads + 15) & ~15L;  /* 64-byte aligned float32 chunks */
    for (int k = 0; k < threads; ++k) {
        long lo = (long)k * chunk, hi = lo + chunk;
        if (lo > n) lo = n;
        if (hi > n) hi = n;
        jobs[k] = (adam_job){lo, hi, p, m, v, g, out, step_size, beta1, beta2, eps, bc2_sqrt, inv_scale};
    }
    int failed = 0;
    for (int k = 1; k < threads; ++k)
        started[k] = pthread_create(&ids[k], 0, adam_thread, &jobs[k]) == 0;
    adam_range(&jobs[0]);
    for (int k = 1; k < threads; ++k) {
        if (started[k]) {
            pthread_join(ids[k], 0);
        } else {
            adam_range(&jobs[k]);
            failed = 1;
        }
    }
    return failed;
}

/* Sum of squares of n bfloat16 values, accumulated in float32 over blocks and in double across
 * them (the squared norm of the gradient, for the clip). */
double bf16_sum_of_squares(long n, const uint16_t *g) {
    double total = 0.0;
    for (long lo = 0; lo < n; lo += 4096) {
        const long hi = lo + 4096 < n ? lo + 4096 : n;
        float lanes[16] = {0};  /* 16 partial sums, so that the compiler vectorises the loop */
        long i = lo;
        for (; i + 16 <= hi; i += 16)
            for (int k = 0; k < 16; ++k) {
                const float x = bf16_to_f32(g[i + k]);
                lanes[k] += x * x;
            }
        float s = 0.0f;
        for (; i < hi; ++i) {
            const float x = bf16_to_f32(g[i]);
            s += x * x;
        }
        for (int k = 0; k < 16; ++k) s += lanes[k];
        total += s;
    }
    return total;
}
