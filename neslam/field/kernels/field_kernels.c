/* Fused CPU kernels of the neural field's hot path (loaded by neslam/field/fused.py), float32,
 * row-major: the decoders' hidden layers, the dense grids' trilinear lookup and the hash
 * encoding, each with its first-order backward. Each replaces a chain of PyTorch ops that made
 * one pass through memory per elementwise step. Every loop runs in a fixed order: a run
 * repeats bit for bit on one machine.
 *
 * Decoders: width H fixed at compile time (-DH=32). The first layer's matmul stays in
 * PyTorch; what follows it runs per block of P points, its activations in registers and L1.
 *
 * Forward:  h_0 = relu(pre[:, :H] + b_0); h_l = relu(W_l h_{l-1} + b_l (+ pre[:, H:] at the
 *           skip layer)); out = W_head h_{L-1} + b_head.
 * Backward: the gradient of the pre-activation of every layer, from those of out and h_{L-1}.
 */
#include <math.h>
#include <stdint.h>

#ifndef H
#define H 32
#endif
#define P 4

/* store layer l's activations h of points s .. s + np into acts and/or masks (L, n, H) */
static inline void keep_layer(float *acts, unsigned char *masks, int l, long n, long s, int np,
                              const float h[P][H]) {
    for (int p = 0; p < np; p++)
        for (int j = 0; j < H; j++) {
            const long r = ((long)l * n + s + p) * H + j;
            if (acts) acts[r] = h[p][j];
            if (masks) masks[r] = h[p][j] > 0.f;
        }
}

/* pre (n, H or 2H), b (L, H), wt (L-1, H, H) with wt[l-1][i][j] = W_l[j][i], wh (O, H);
 * out (n, O), hl (n, H); for a backward pass either acts (L, n, H), the activations (weight
 * gradients need them), or masks (L, n, H) bytes, which units were active (enough for the
 * input gradient, a quarter of the memory traffic); both 0 without one. The head's dot
 * products are summed in SIMD lanes (-fopenmp-simd), in a fixed order. */
void chain_forward(const float *pre, long n, int L, int skip, const float *b, const float *wt,
                   const float *wh, const float *bh, int O, float *out, float *hl,
                   float *acts, unsigned char *masks) {
    const int ldp = skip > 0 ? 2 * H : H;
    float h[P][H], acc[P][H];
    for (long s = 0; s < n; s += P) {
        const int np = n - s < P ? (int)(n - s) : P;
        for (int p = 0; p < P; p++) {
            const float *row = pre + (s + (p < np ? p : 0)) * ldp;
            for (int j = 0; j < H; j++) {
                const float v = row[j] + b[j];
                h[p][j] = v > 0.f ? v : 0.f;
            }
        }
        keep_layer(acts, masks, 0, n, s, np, h);
        for (int l = 1; l < L; l++) {
            const float *w = wt + (long)(l - 1) * H * H, *bl = b + (long)l * H;
            for (int p = 0; p < P; p++)
                for (int j = 0; j < H; j++) acc[p][j] = bl[j];
            for (int i = 0; i < H; i++) {
                const float *wi = w + i * H;
                for (int p = 0; p < P; p++) {
                    const float x = h[p][i];
                    for (int j = 0; j < H; j++) acc[p][j] += x * wi[j];
                }
            }
            if (l == skip)
                for (int p = 0; p < P; p++) {
                    const float *row = pre + (s + (p < np ? p : 0)) * ldp + H;
                    for (int j = 0; j < H; j++) acc[p][j] += row[j];
                }
            for (int p = 0; p < P; p++)
                for (int j = 0; j < H; j++) h[p][j] = acc[p][j] > 0.f ? acc[p][j] : 0.f;
            keep_layer(acts, masks, l, n, s, np, h);
        }
        for (int p = 0; p < np; p++) {
            for (int j = 0; j < H; j++) hl[(s + p) * H + j] = h[p][j];
            for (int o = 0; o < O; o++) {
                float v = 0.f;
#pragma omp simd reduction(+ : v)
                for (int j = 0; j < H; j++) v += h[p][j] * wh[o * H + j];
                out[(s + p) * O + o] = v + bh[o];
            }
        }
    }
}

/* acts or masks (L, n, H) from chain_forward (one of them, the other 0), w (L-1, H, H) with
 * w[l-1][j][i] = W_l[j][i], wh (O, H); g_out (n, O) or 0, g_hl (n, H) or 0 -> gpre (L, n, H):
 * gradient of each layer's pre-activation (or 0), and g_in (n, H or 2H) (or 0): the gradient
 * of chain_forward's pre, layer 0's columns then the skip layer's (all a frozen decoder's
 * backward needs, without the other layers' stores or a later copy). */
void chain_backward(const float *acts, const unsigned char *masks, long n, int L,
                    const float *w, const float *wh, int O, const float *g_out,
                    const float *g_hl, float *gpre, int skip, float *g_in) {
    const int ldi = skip > 0 ? 2 * H : H;
    float g[P][H], gp[P][H];
    for (long s = 0; s < n; s += P) {
        const int np = n - s < P ? (int)(n - s) : P;
        for (int p = 0; p < P; p++) {
            const long r = s + (p < np ? p : 0);
            for (int j = 0; j < H; j++) g[p][j] = g_hl ? g_hl[r * H + j] : 0.f;
            if (g_out)
                for (int o = 0; o < O; o++) {
                    const float go = g_out[r * O + o];
                    for (int j = 0; j < H; j++) g[p][j] += go * wh[o * H + j];
                }
        }
        for (int l = L - 1; l >= 0; l--) {
            for (int p = 0; p < P; p++) {
                const long r = (long)l * n + s + (p < np ? p : 0);
                if (masks)
                    for (int j = 0; j < H; j++) gp[p][j] = masks[r * H + j] ? g[p][j] : 0.f;
                else
                    for (int j = 0; j < H; j++) gp[p][j] = acts[r * H + j] > 0.f ? g[p][j] : 0.f;
            }
            if (gpre)
                for (int p = 0; p < np; p++)
                    for (int j = 0; j < H; j++) gpre[((long)l * n + s + p) * H + j] = gp[p][j];
            if (g_in && (l == 0 || l == skip))
                for (int p = 0; p < np; p++)
                    for (int j = 0; j < H; j++) g_in[(s + p) * ldi + (l ? H : 0) + j] = gp[p][j];
            if (l == 0) break;
            const float *wl = w + (long)(l - 1) * H * H;
            for (int p = 0; p < P; p++)
                for (int i = 0; i < H; i++) g[p][i] = 0.f;
            for (int j = 0; j < H; j++) {
                const float *wj = wl + j * H;
                for (int p = 0; p < P; p++) {
                    const float x = gp[p][j];
                    for (int i = 0; i < H; i++) g[p][i] += x * wj[i];
                }
            }
        }
    }
}

/* Trilinear lookup in a channel-last grid, as neslam.field.grids.trilinear_table: table
 * (dz * dy * dx, C), vertex coordinates u (n, 3) clamped to the grid (border values outside)
 * -> out (n, C). Corners in x-fastest order; weights from the fractional position. */
/* corner c's (x-fastest) per-axis factors a (1 - f or f), and d w_c / d f (slopes): the
 * weight of corner c is a[0] a[1] a[2] */
static inline void corner_axes(const float f[3], int c, float a[3]) {
    a[0] = c & 1 ? f[0] : 1.f - f[0];
    a[1] = c & 2 ? f[1] : 1.f - f[1];
    a[2] = c & 4 ? f[2] : 1.f - f[2];
}

static inline float corner_weight(const float f[3], int c) {
    float a[3];
    corner_axes(f, c, a);
    return a[0] * a[1] * a[2];
}

static inline void corner_slopes(const float a[3], int c, float sl[3]) {
    sl[0] = (c & 1 ? 1.f : -1.f) * a[1] * a[2];
    sl[1] = (c & 2 ? 1.f : -1.f) * a[0] * a[2];
    sl[2] = (c & 4 ? 1.f : -1.f) * a[0] * a[1];
}

static inline long cell(const float *u, long dx, long dy, long dz, float f[3], float dclamp[3]) {
    const long d[3] = {dx, dy, dz};
    long i[3];
    for (int a = 0; a < 3; a++) {
        const float hi = (float)(d[a] - 1);
        float v = u[a];
        /* d clamp / d u as torch.maximum / torch.minimum give it: 1 inside, 1/2 on a tie;
         * NaN reads vertex 0 with no gradient (never memory outside the table) */
        float g = 1.f;
        if (!(v > 0.f)) { g = v == 0.f ? 0.5f : 0.f; v = 0.f; }
        if (!(v < hi)) { g = v == hi ? 0.5f * g : 0.f; v = hi; }
        float fl = floorf(v);
        if (fl > hi - 1.f) fl = hi - 1.f;
        i[a] = (long)fl;
        f[a] = v - fl;
        dclamp[a] = g;
    }
    return (i[2] * dy + i[1]) * dx + i[0];
}

void tri_forward(const float *table, long C, long dx, long dy, long dz, const float *u, long n,
                 float *out) {
    const long offs[8] = {0, 1, dx, dx + 1, dx * dy, dx * dy + 1, dx * dy + dx, dx * dy + dx + 1};
    for (long k = 0; k < n; k++) {
        float f[3], dc[3], w[8];
        const long base = cell(u + 3 * k, dx, dy, dz, f, dc);
        for (int c = 0; c < 8; c++) w[c] = corner_weight(f, c);
        float *o = out + k * C;
        for (long j = 0; j < C; j++) o[j] = 0.f;
        for (int c = 0; c < 8; c++) {
            const float *t = table + (base + offs[c]) * C;
            for (long j = 0; j < C; j++) o[j] += w[c] * t[j];
        }
    }
}

/* g (n, C) -> g_table (rows * C, accumulated into; or 0) and g_u (n, 3, or 0) */
void tri_backward(const float *table, long C, long dx, long dy, long dz, const float *u, long n,
                  const float *g, float *g_table, float *g_u) {
    const long offs[8] = {0, 1, dx, dx + 1, dx * dy, dx * dy + 1, dx * dy + dx, dx * dy + dx + 1};
    for (long k = 0; k < n; k++) {
        float f[3], dc[3], w[8];
        const long base = cell(u + 3 * k, dx, dy, dz, f, dc);
        const float *gk = g + k * C;
        for (int c = 0; c < 8; c++) w[c] = corner_weight(f, c);
        if (g_table)
            for (int c = 0; c < 8; c++) {
                float *t = g_table + (base + offs[c]) * C;
                for (long j = 0; j < C; j++) t[j] += w[c] * gk[j];
            }
        if (g_u) {
            /* d out / d f_a = sum_c s_{c,a} t_c with s_{c,a} = +-(product of the other two
             * weights); gu_a = g . that, summed in 16 lanes (vectorised, fixed order) */
            float gu[3] = {0.f, 0.f, 0.f};
            float lane[3][16];
            for (int a = 0; a < 3; a++)
                for (int l = 0; l < 16; l++) lane[a][l] = 0.f;
            for (int c = 0; c < 8; c++) {
                const float *t = table + (base + offs[c]) * C;
                float a[3], sl[3];
                corner_axes(f, c, a);
                corner_slopes(a, c, sl);
                const float s0 = sl[0], s1 = sl[1], s2 = sl[2];
                long j = 0;
                for (; j + 16 <= C; j += 16)
                    for (int l = 0; l < 16; l++) {
                        const float gt = gk[j + l] * t[j + l];
                        lane[0][l] += s0 * gt;
                        lane[1][l] += s1 * gt;
                        lane[2][l] += s2 * gt;
                    }
                for (; j < C; j++) {
                    const float gt = gk[j] * t[j];
                    gu[0] += s0 * gt;
                    gu[1] += s1 * gt;
                    gu[2] += s2 * gt;
                }
            }
            for (int a = 0; a < 3; a++)
                for (int l = 0; l < 16; l++) gu[a] += lane[a][l];
            for (int a = 0; a < 3; a++) g_u[3 * k + a] = gu[a] * dc[a];
        }
    }
}

/* Multi-resolution hash encoding, as neslam.field.hashgrid.HashGrid: L levels of T rows of F
 * features in table (L * T, F); level l reads vertex (i, j, k) at row l T + ((i p0) ^ (j p1) ^
 * (k p2)) mod T with 32-bit wrapping products. x (n, 3) world points -> out (n, L * F). */
static const uint32_t PRIMES[3] = {1u, 2654435761u, 805459861u};

static inline void hash_cell(const float *x, float inv, long T, long l, long rows[8], float f[3]) {
    uint32_t h[3][2];
    for (int a = 0; a < 3; a++) {
        const float u = x[a] * inv;
        const float fl = floorf(u);
        f[a] = u - fl;
        /* a NaN or huge coordinate hashes some row in range: never memory outside the table */
        const int32_t i = (fl == fl && fl > -2147483520.f && fl < 2147483520.f) ? (int32_t)fl : 0;
        h[a][0] = (uint32_t)i * PRIMES[a];
        h[a][1] = (uint32_t)(i + 1) * PRIMES[a];
    }
    for (int c = 0; c < 8; c++)
        rows[c] = l * T + (long)((h[0][c & 1] ^ h[1][(c >> 1) & 1] ^ h[2][c >> 2]) & (T - 1));
}

void hash_forward(const float *table, long F, long T, int L, const float *inv, const float *x,
                  long n, float *out) {
    for (long k = 0; k < n; k++)
        for (int l = 0; l < L; l++) {
            long rows[8];
            float f[3];
            hash_cell(x + 3 * k, inv[l], T, l, rows, f);
            float *o = out + (k * L + l) * F;
            for (long j = 0; j < F; j++) o[j] = 0.f;
            for (int c = 0; c < 8; c++) {
                const float w = corner_weight(f, c);
                const float *t = table + rows[c] * F;
                for (long j = 0; j < F; j++) o[j] += w * t[j];
            }
        }
}

/* g (n, L * F) -> g_table ((L * T) * F, accumulated into; or 0), g_x (n, 3, or 0) */
void hash_backward(const float *table, long F, long T, int L, const float *inv, const float *x,
                   long n, const float *g, float *g_table, float *g_x) {
    for (long k = 0; k < n; k++) {
        float gx[3] = {0.f, 0.f, 0.f};
        for (int l = 0; l < L; l++) {
            long rows[8];
            float f[3];
            hash_cell(x + 3 * k, inv[l], T, l, rows, f);
            const float *gk = g + (k * L + l) * F;
            float gf[3] = {0.f, 0.f, 0.f};
            for (int c = 0; c < 8; c++) {
                float a[3];
                corner_axes(f, c, a);
                if (g_table) {
                    float *t = g_table + rows[c] * F;
                    const float w = a[0] * a[1] * a[2];
                    for (long j = 0; j < F; j++) t[j] += w * gk[j];
                }
                if (g_x) {
                    const float *t = table + rows[c] * F;
                    float dot = 0.f;
                    for (long j = 0; j < F; j++) dot += gk[j] * t[j];
                    /* corner_slopes, inline: stored first, the compiler fuses this product
                     * differently and the last bit of g_x changes */
                    gf[0] += (c & 1 ? 1.f : -1.f) * a[1] * a[2] * dot;
                    gf[1] += (c & 2 ? 1.f : -1.f) * a[0] * a[2] * dot;
                    gf[2] += (c & 4 ? 1.f : -1.f) * a[0] * a[1] * dot;
                }
            }
            for (int a = 0; a < 3; a++) gx[a] += gf[a] * inv[l];
        }
        if (g_x)
            for (int a = 0; a < 3; a++) g_x[3 * k + a] = gx[a];
    }
}
