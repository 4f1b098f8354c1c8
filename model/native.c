/* MT-AFA-PredNet written out in C where torch's fixed cost per operator (2-5 us each on 8x12, 4x6 and 2x3 maps)
 * outweighs the arithmetic: training's sequence forward and backward (model/fused.py's equations, lt_seq_*),
 * and the online step (model/mtafa.py `step`, batch 1, no graph: that forward over one step, `lt_step`, in a
 * few dozen loops instead of ~90 torch operators; live/native.py prepares its weights and checks it against
 * the eager step before the control loop uses it). model/native.py compiles this file with the system's C
 * compiler.
 *
 * Layout. The state arrives and leaves as the model's tensors (NCHW, in `flatten_state`'s order:
 * unit outputs per layer, cells per layer, mixed per layer, the prediction). Inside, every map is HWC (the
 * channels of one pixel side by side), and every convolution input is kept in a zero-bordered buffer, so a
 * convolution is, per output pixel, a sum over the k x k taps and input channels of one broadcast input value
 * times a row of output-channel weights: 8 output channels per vector operation. Weights come as
 * [ky][kx][cin][opad] with the output channels padded to a multiple of 8; the candidate block of the gate
 * weights is doubled by the caller, so one sigmoid over all four gate blocks gives tanh(g) = 2 sigmoid(2g) - 1.
 */

#include <math.h>
#include <stdint.h>
#include <string.h>

#define LT_MAXL 8
#define LT_ABI 3

typedef float v8 __attribute__((vector_size(32)));
typedef float v8u __attribute__((vector_size(32), aligned(4)));

typedef struct {
    int32_t L, N, k, pool, head, leak_cell, use_action, action_dim;
    int32_t A[LT_MAXL];     /* target channels per layer (A[0]: the frame's channels) */
    int32_t C[LT_MAXL];     /* unit channels per layer */
    int32_t h[LT_MAXL], w[LT_MAXL];
    int32_t exact[LT_MAXL]; /* tau is exactly 1: R^d = the ConvLSTM output */
    float inv_tau[LT_MAXL];
    float action_scale, last_logit;
    const float *target_w[LT_MAXL], *target_b[LT_MAXL]; /* index 1..L-1, Eq 6 */
    const float *pred_w[LT_MAXL], *pred_b[LT_MAXL];     /* Eq 7 */
    const float *gate_w[LT_MAXL], *gate_b[LT_MAXL];     /* Eq 9 */
    const float *deconv_w[LT_MAXL], *deconv_b[LT_MAXL]; /* index 0..L-2: [py][px][cin][cout], [cout] */
    const float *att_w, *att_b;                         /* (L N, A), (L N), Eq 5 */
    float *scratch;                                     /* lt_scratch_floats() floats, zeroed once */
} lt_net;

int lt_abi(void) { return LT_ABI; }

static int round8(int n) { return (n + 7) / 8 * 8; }

static int gate_in_channels(const lt_net *n, int l) { return 2 * n->A[l] + n->C[l] * (l + 1 < n->L ? 2 : 1); }

static long padded_pixels(const lt_net *n, int l) {
    return (long)(n->h[l] + n->k - 1) * (n->w[l] + n->k - 1);
}

/* out[p][o] = bias[o] + sum_{ky, kx, c} in[(y + ky) wp + x + kx][c] w[ky][kx][c][o] for the h x w pixels p of
 * a zero-bordered input with `ld` floats per pixel (the first `cin` read). Output channels in blocks of NB
 * vectors, pixels in tiles of PX (in raster order across rows), the PX NB sums held in registers: each weight
 * vector loaded serves PX pixels, and PX NB independent sums keep the FMA units busy (one vector of outputs
 * and two pixels left them waiting on each sum's latency). CONV_TILE: the PX pixels from p. */
#define CONV_TILE(NB, PX)                                                                                       \
    do {                                                                                                        \
        const float *base[PX];                                                                                  \
        v8 a[PX][NB];                                                                                           \
        for (int i = 0; i < PX; i++) {                                                                          \
            int y = (p + i) / w, x = (p + i) % w;                                                               \
            base[i] = in + ((long)y * wp + x) * ld;                                                             \
            for (int b = 0; b < NB; b++) a[i][b] = bias ? *(const v8u *)(bias + 8 * (v0 + b)) : (v8){0};        \
        }                                                                                                       \
        for (int ky = 0; ky < k; ky++)                                                                          \
            for (int kx = 0; kx < k; kx++) {                                                                    \
                const long tap = ((long)ky * wp + kx) * ld;                                                     \
                const float *wk = wt + (long)(ky * k + kx) * cin * opad + 8 * v0;                               \
                for (int c = 0; c < cin; c++, wk += opad) {                                                     \
                    v8 wv[NB];                                                                                  \
                    for (int b = 0; b < NB; b++) wv[b] = *(const v8u *)(wk + 8 * b);                            \
                    for (int i = 0; i < PX; i++) {                                                              \
                        float u = base[i][tap + c];                                                             \
                        for (int b = 0; b < NB; b++) a[i][b] += u * wv[b];                                      \
                    }                                                                                           \
                }                                                                                               \
            }                                                                                                   \
        for (int i = 0; i < PX; i++) {                                                                          \
            float *o = out + (long)(p + i) * opad + 8 * v0;                                                     \
            for (int b = 0; b < NB; b++) *(v8u *)(o + 8 * b) = a[i][b];                                         \
        }                                                                                                       \
    } while (0)
#define CONV_BLOCK(NB, PX)                                                                                      \
    static void conv_block##NB(const float *in, int ld, int cin, int h, int w, int k, const float *wt,          \
                               const float *bias, int opad, int v0, float *out) {                               \
        const int wp = w + k - 1, hw = h * w;                                                                   \
        int p = 0;                                                                                              \
        for (; p + PX <= hw; p += PX) CONV_TILE(NB, PX);                                                        \
        for (; p < hw; p++) CONV_TILE(NB, 1); /* the last pixels one by one */                                  \
    }
CONV_BLOCK(1, 6)
CONV_BLOCK(2, 4)
CONV_BLOCK(3, 2)
CONV_BLOCK(4, 2)

static void conv(const float *in, int ld, int cin, int h, int w, int k, const float *wt, const float *bias,
                 int opad, float *out) {
    int vectors = opad / 8;
    for (int v0 = 0; v0 < vectors; v0 += 4) {
        switch (vectors - v0 >= 4 ? 4 : vectors - v0) {
        case 4: conv_block4(in, ld, cin, h, w, k, wt, bias, opad, v0, out); break;
        case 3: conv_block3(in, ld, cin, h, w, k, wt, bias, opad, v0, out); break;
        case 2: conv_block2(in, ld, cin, h, w, k, wt, bias, opad, v0, out); break;
        default: conv_block1(in, ld, cin, h, w, k, wt, bias, opad, v0, out); break;
        }
    }
}

/* exp(x) for x in float range to about 1e-7 relative (Cephes' expf polynomial), written so that a loop of it
 * vectorises. */
static inline float exp_approx(float x) {
    x = x < -87.0f ? -87.0f : (x > 88.0f ? 88.0f : x);
    float fn = __builtin_floorf(x * 1.44269504088896341f + 0.5f);
    float r = x - fn * 0.693359375f + fn * 2.12194440e-4f;
    float p = 1.9875691500e-4f;
    p = p * r + 1.3981999507e-3f;
    p = p * r + 8.3334519073e-3f;
    p = p * r + 4.1665795894e-2f;
    p = p * r + 1.6666665459e-1f;
    p = p * r + 5.0000001201e-1f;
    p = p * r * r + r + 1.0f;
    union { int32_t i; float f; } scale;
    scale.i = ((int32_t)fn + 127) << 23;
    return p * scale.f;
}

static inline float sigmoid(float x) { return 1.0f / (1.0f + exp_approx(-x)); }

/* y[i] += a x[i] for i < n; the channel counts of a layer (4, 8) as fixed-size loops the compiler unrolls into
 * vector operations. */
static inline __attribute__((always_inline)) void axpy(float *restrict y, float a, const float *restrict x, int n) {
    switch (n) {
    case 4: for (int i = 0; i < 4; i++) y[i] += a * x[i]; break;
    case 8: for (int i = 0; i < 8; i++) y[i] += a * x[i]; break;
    case 16: for (int i = 0; i < 16; i++) y[i] += a * x[i]; break;
    default: for (int i = 0; i < n; i++) y[i] += a * x[i]; break;
    }
}

/* The interior of a zero-bordered HWC buffer: pixel (y, x) of an h x w map. */
static inline float *interior(float *pad, int w, int k, int ld, int y, int x) {
    int r = k / 2;
    return pad + ((long)(y + r) * (w + k - 1) + x + r) * ld;
}

/* ============================================================================================================
 * Training: model/fused.py's sequence forward and its written-out backward, batch B over T steps, with the
 * large gate convolutions left to the caller (torch's oneDNN kernels, `lib[l]`) and everything else here:
 * the error units, the target and prediction convolutions, the pooling, the ConvLSTM gates, cells and leaks,
 * the attention mix, the DeConv and the pixel head, forward and backward, and the weight gradients of every
 * convolution done here. model/native.py drives it step by step; the equations and their order are those of
 * model/fused.py `_Forward` and `_Backward` (the comments there explain each term).
 *
 * Buffers are HWC per (t, b): row (t B + b) of a (T B, h, w, channels) array. Weight layouts as above, and for
 * the input gradients [ky][kx][cout][opad(cin)] with the taps flipped (the module's weights, g not doubled).
 * Weight gradients accumulate in the forward layouts. */

typedef struct {
    lt_net net; /* dims; forward weights (the gate candidate blocks doubled) */
    int32_t B, T, detach, learn_tau, lib[LT_MAXL];
    const float *target_wt[LT_MAXL], *pred_wt[LT_MAXL], *gate_wt[LT_MAXL];
    const float *frames;    /* (B, T, A0, H, W) */
    const float *attention; /* (B, T, L, N) */
    float *G[LT_MAXL];      /* (T B, h, w, Cin): [E_l(t) | R_l(t) | DeConv(R_{l+1}(t + 1))] */
    float *SIG[LT_MAXL];    /* ((T - 1) B, h, w, 4 N C): sigmoid of i, f, o and of 2 g */
    float *CT[LT_MAXL];     /* ((T - 1) B, h, w, N C): tanh of S_{t+1}'s cells */
    float *CELL[LT_MAXL], *UNIT[LT_MAXL]; /* (T B, h, w, N C): S_t's */
    float *MIX[LT_MAXL];    /* (T B, h, w, C) */
    float *TGT[LT_MAXL], *UPP[LT_MAXL];   /* (T B, h, w, A): X_l(t) and X^_l(t), each after its ReLU, l >= 1 */
    int32_t *IDX[LT_MAXL];  /* (T B, h, w, A): the pooling's maximum, a pixel of layer l - 1 */
    float *LOGIT;           /* ((T - 1) B, H, W, A0) */
    float *predictions;     /* (B, T, A0, H, W) */
    float *layer_errors;    /* (B, T, L) */
    float *squared;         /* (B, T) */
    const float *grad_predictions, *grad_layer_errors, *grad_squared; /* or NULL */
    float *DZ[LT_MAXL];     /* lib layers: ((T - 1) B, h, w, 4 N C) the gates' pre-activation gradients */
    float *dU[2][LT_MAXL], *dC[2][LT_MAXL], *dM[2][LT_MAXL], *dP[2]; /* (B, h, w, ...) */
    float *dE[LT_MAXL];     /* (B, h, w, 2 A) the error units' gradients from the gates and the layer above */
    int32_t cur;            /* the set of dU, dC, dM, dP that holds S_{t+1}'s (then S_t's) gradients */
    float *grad_attention;  /* (B, T, L, N) */
    double grad_tau[LT_MAXL];
    float *g_target_w[LT_MAXL], *g_target_b[LT_MAXL], *g_pred_w[LT_MAXL], *g_pred_b[LT_MAXL];
    float *g_gate_w[LT_MAXL], *g_gate_b[LT_MAXL], *g_deconv_w[LT_MAXL], *g_deconv_b[LT_MAXL];
    float *scratch;         /* lt_seq_scratch_floats() floats, zeroed once (the zero borders) */
} lt_seq;

typedef struct {
    float *padE[LT_MAXL], *padM[LT_MAXL], *padG[LT_MAXL];            /* inputs of the convolutions done here */
    float *padDlogit, *padDupp[LT_MAXL], *padDpre[LT_MAXL], *padDz[LT_MAXL]; /* their output gradients */
    float *out, *out2, *dlogit, *dupp, *dpre, *dz, *grad_in, *gu; /* per-sample temporaries */
} seq_scratch_t;

#define TAKE(ptr, count) do { (ptr) = base ? base + at : 0; at += ((count) + 7) / 8 * 8; } while (0)

static long pad_size(const lt_net *n, int l, int channels) { return padded_pixels(n, l) * channels; }

static long seq_layout(const lt_seq *q, seq_scratch_t *s) {
    const lt_net *n = &q->net;
    seq_scratch_t sizing;
    float *base = q->scratch;
    long at = 0, most = 0;
    if (!s) s = &sizing;
    for (int l = 0; l < n->L; l++) {
        long hw = (long)n->h[l] * n->w[l];
        int nc = n->N * n->C[l];
        TAKE(s->padE[l], pad_size(n, l, 2 * n->A[l]));
        TAKE(s->padM[l], pad_size(n, l, n->C[l]));
        TAKE(s->padG[l], pad_size(n, l, gate_in_channels(n, l)));
        TAKE(s->padDupp[l], pad_size(n, l, n->A[l]));
        TAKE(s->padDpre[l], l > 0 ? pad_size(n, l - 1, n->A[l]) : 0);
        TAKE(s->padDz[l], pad_size(n, l, 4 * nc));
        long sizes[6] = {hw * round8(4 * nc), hw * round8(gate_in_channels(n, l)), hw * round8(n->A[l]),
                         hw * round8(n->C[l]), hw * round8(2 * n->A[l]),
                         l > 0 ? (long)n->h[l - 1] * n->w[l - 1] *
                                     round8(n->A[l] > 2 * n->A[l - 1] ? n->A[l] : 2 * n->A[l - 1]) : 0};
        for (int i = 0; i < 6; i++) most = sizes[i] > most ? sizes[i] : most;
    }
    TAKE(s->padDlogit, pad_size(n, 0, n->A[0]));
    TAKE(s->out, most);
    TAKE(s->out2, most);
    TAKE(s->dlogit, most);
    TAKE(s->dupp, most);
    TAKE(s->dpre, most);
    TAKE(s->dz, most);
    TAKE(s->grad_in, most);
    TAKE(s->gu, most);
    return at;
}

long lt_seq_scratch_floats(const lt_seq *q) { return seq_layout(q, 0); }

/* count channels of each pixel of an h x w map (ld_src floats a pixel) into a zero-bordered buffer. */
static void pad_copy(float *pad, int h, int w, int k, int ld_pad, const float *src, int ld_src, int count) {
    for (int y = 0; y < h; y++)
        for (int x = 0; x < w; x++)
            memcpy(interior(pad, w, k, ld_pad, y, x), src + ((long)y * w + x) * ld_src, sizeof(float) * count);
}

/* dw[ky][kx][c][o] += sum_p in[p + tap][c] dout[p][o] for the cin channels of a zero-bordered input and the opad
 * channels of dout (ldo floats a pixel, ldo >= opad), in blocks of up to NB vectors of output channels held in
 * registers; db[o] += sum_p dout[p][o] where db is given. */
#define WGRAD_BLOCK(NB)                                                                                         \
    static void wgrad_block##NB(const float *in, int ld, int cin, int h, int w, int k, const float *dout,       \
                                int ldo, int opad, int v0, float *dw) {                                         \
        int wp = w + k - 1;                                                                                     \
        for (int ky = 0; ky < k; ky++)                                                                          \
            for (int kx = 0; kx < k; kx++)                                                                      \
                for (int c = 0; c < cin; c++) {                                                                 \
                    float *row = dw + ((long)(ky * k + kx) * cin + c) * opad + 8 * v0;                          \
                    v8 acc[NB];                                                                                 \
                    for (int b = 0; b < NB; b++) acc[b] = (v8){0};                                              \
                    for (int y = 0; y < h; y++) {                                                               \
                        const float *px = in + ((long)(y + ky) * wp + kx) * ld + c;                             \
                        const float *g = dout + (long)y * w * ldo + 8 * v0;                                     \
                        for (int x = 0; x < w; x++, px += ld, g += ldo) {                                       \
                            float v = *px;                                                                      \
                            for (int b = 0; b < NB; b++) acc[b] += v * *(const v8u *)(g + 8 * b);              \
                        }                                                                                       \
                    }                                                                                           \
                    for (int b = 0; b < NB; b++) *(v8u *)(row + 8 * b) += acc[b];                               \
                }                                                                                               \
    }
WGRAD_BLOCK(1)
WGRAD_BLOCK(2)
WGRAD_BLOCK(3)
WGRAD_BLOCK(4)

static void conv_weight_grad(const float *in, int ld, int cin, int h, int w, int k, const float *dout, int ldo,
                             int opad, float *dw, float *db) {
    int vectors = opad / 8;
    for (int v0 = 0; v0 < vectors; v0 += 4) {
        switch (vectors - v0 >= 4 ? 4 : vectors - v0) {
        case 4: wgrad_block4(in, ld, cin, h, w, k, dout, ldo, opad, v0, dw); break;
        case 3: wgrad_block3(in, ld, cin, h, w, k, dout, ldo, opad, v0, dw); break;
        case 2: wgrad_block2(in, ld, cin, h, w, k, dout, ldo, opad, v0, dw); break;
        default: wgrad_block1(in, ld, cin, h, w, k, dout, ldo, opad, v0, dw); break;
        }
    }
    if (db)
        for (long p = 0; p < (long)h * w; p++)
            for (int o = 0; o < opad; o++) db[o] += dout[p * ldo + o];
}

static inline float relu(float x) { return x > 0.0f ? x : 0.0f; }

static long rows(const lt_seq *q, int t, int b) { return (long)t * q->B + b; }

/* Eq 9 over one sample's hw pixels of nc = N C values, the activated gates pixel by pixel (i, f, o, sigmoid(2 g),
 * nc each: 4 nc floats a pixel, as the gate convolution's output). */
static inline __attribute__((always_inline)) void seq_lstm(const float *restrict sig, int hw, int nc, float it,
                                                           const float *restrict c_old, const float *restrict u_old,
                                                           float *restrict c_new, float *restrict u_new,
                                                           float *restrict ct, const int leak_cell, const int exact) {
    for (int p = 0; p < hw; p++) {
        const float *restrict i_g = sig + (long)p * 4 * nc, *restrict f_g = i_g + nc, *restrict o_g = i_g + 2 * nc;
        const float *restrict s_g = i_g + 3 * nc;
        long at = (long)p * nc;
        for (int e = 0; e < nc; e++) {
            float co = c_old[at + e];
            float cell = f_g[e] * co + i_g[e] * (2.0f * s_g[e] - 1.0f);
            if (leak_cell) cell = co + it * (cell - co);
            float tanh_cell = 2.0f * sigmoid(2.0f * cell) - 1.0f, output = o_g[e] * tanh_cell;
            c_new[at + e] = cell;
            ct[at + e] = tanh_cell;
            u_new[at + e] = exact ? output : u_old[at + e] + it * (output - u_old[at + e]);
        }
    }
}

/* Undo seq_lstm: from the units' and cells' gradients of S_{t+1} (gu with Eq 10's share already in), the gates'
 * pre-activation gradients into dz (ldz floats a pixel; g's for the module's weights, not doubled) and S_t's. */
static inline __attribute__((always_inline)) void seq_lstm_back(const float *restrict sig, int hw, int nc, float it,
                                                                const float *restrict c_old, const float *restrict ct,
                                                                const float *restrict gu, const float *restrict dc,
                                                                float *restrict dz, int ldz, float *restrict du_prev,
                                                                float *restrict dc_prev, const int leak_cell,
                                                                const int exact) {
    for (int p = 0; p < hw; p++) {
        const float *restrict i_g = sig + (long)p * 4 * nc, *restrict f_g = i_g + nc, *restrict o_g = i_g + 2 * nc;
        const float *restrict s_g = i_g + 3 * nc;
        float *restrict z = dz + (long)p * ldz;
        long at = (long)p * nc;
        for (int e = 0; e < nc; e++) {
            float g_u = gu[at + e];
            float gout = exact ? g_u : g_u * it;
            du_prev[at + e] = exact ? 0.0f : g_u * (1.0f - it);
            float i = i_g[e], f = f_g[e], o = o_g[e], cand = 2.0f * s_g[e] - 1.0f, t = ct[at + e];
            z[2 * nc + e] = gout * t * o * (1.0f - o);
            float gc = dc[at + e] + gout * o * (1.0f - t * t), leaked = 0.0f;
            if (leak_cell) {
                leaked = gc * (1.0f - it);
                gc = gc * it;
            }
            z[nc + e] = gc * c_old[at + e] * f * (1.0f - f);
            z[e] = gc * cand * i * (1.0f - i);
            z[3 * nc + e] = gc * i * (1.0f - cand * cand);
            dc_prev[at + e] = leaked + gc * f;
        }
    }
}

int lt_seq_init(lt_seq *q, const float *const *state) {
    const lt_net *n = &q->net;
    const int L = n->L, N = n->N, B = q->B;
    for (int b = 0; b < B; b++) {
        for (int l = 0; l < L; l++) {
            int hw = n->h[l] * n->w[l], nc = N * n->C[l], C = n->C[l];
            const float *units = state[l] + (long)b * nc * hw, *cells = state[L + l] + (long)b * nc * hw;
            const float *mixed = state[2 * L + l] + (long)b * C * hw;
            float *u = q->UNIT[l] + rows(q, 0, b) * hw * nc, *c = q->CELL[l] + rows(q, 0, b) * hw * nc;
            float *m = q->MIX[l] + rows(q, 0, b) * hw * C;
            for (int j = 0; j < nc; j++)
                for (int p = 0; p < hw; p++) {
                    u[p * nc + j] = units[j * hw + p];
                    c[p * nc + j] = cells[j * hw + p];
                }
            for (int j = 0; j < C; j++)
                for (int p = 0; p < hw; p++) m[p * C + j] = mixed[j * hw + p];
        }
        long size = (long)n->A[0] * n->h[0] * n->w[0];
        memcpy(q->predictions + (long)b * q->T * size, state[3 * L] + b * size, sizeof(float) * size);
    }
    return 0;
}

/* Eq 6-8 at step t: S_t's predictions scored on frame t, for every sample. */
int lt_seq_bottom_up(lt_seq *q, int t) {
    const lt_net *n = &q->net;
    seq_scratch_t s;
    seq_layout(q, &s);
    const int L = n->L, B = q->B, T = q->T, k = n->k, pool = n->pool;
    for (int b = 0; b < B; b++) {
        int H = n->h[0], W = n->w[0], HW = H * W, A0 = n->A[0], ld0 = gate_in_channels(n, 0);
        const float *frame = q->frames + ((long)b * T + t) * A0 * HW;
        const float *pred = q->predictions + ((long)b * T + t) * A0 * HW;
        float *e0 = q->G[0] + rows(q, t, b) * HW * ld0;
        double sq = 0.0, ab = 0.0;
        for (int c = 0; c < A0; c++)
            for (int p = 0; p < HW; p++) {
                float d = frame[c * HW + p] - pred[c * HW + p];
                e0[p * ld0 + c] = relu(d);
                e0[p * ld0 + A0 + c] = relu(-d);
                sq += (double)d * d;
                ab += fabsf(d);
            }
        q->squared[(long)b * T + t] = (float)(sq / ((double)A0 * HW));
        q->layer_errors[((long)b * T + t) * L] = (float)(ab / (2.0 * A0 * HW));
        for (int l = 0; l < L; l++) { /* R_l(t) into the gate input */
            int hw = n->h[l] * n->w[l], C = n->C[l], ld = gate_in_channels(n, l);
            const float *m = q->MIX[l] + rows(q, t, b) * hw * C;
            float *g = q->G[l] + rows(q, t, b) * hw * ld + 2 * n->A[l];
            for (int p = 0; p < hw; p++) memcpy(g + (long)p * ld, m + (long)p * C, sizeof(float) * C);
        }
        for (int l = 1; l < L; l++) {
            int hb = n->h[l - 1], wb = n->w[l - 1], h = n->h[l], w = n->w[l], hw = h * w, a = n->A[l];
            int ab_ = 2 * n->A[l - 1], ldb = gate_in_channels(n, l - 1), ld = gate_in_channels(n, l), opad = round8(a);
            pad_copy(s.padE[l - 1], hb, wb, k, ab_, q->G[l - 1] + rows(q, t, b) * hb * wb * ldb, ldb, ab_);
            conv(s.padE[l - 1], ab_, ab_, hb, wb, k, n->target_w[l], n->target_b[l], opad, s.out);
            float *tgt = q->TGT[l] + rows(q, t, b) * hw * a;
            int32_t *idx = q->IDX[l] + rows(q, t, b) * hw * a;
            for (int y = 0; y < h; y++)
                for (int x = 0; x < w; x++)
                    for (int c = 0; c < a; c++) {
                        int best = (y * pool) * wb + x * pool;
                        float top = s.out[(long)best * opad + c];
                        for (int py = 0; py < pool; py++)
                            for (int px = 0; px < pool; px++) {
                                int at = (y * pool + py) * wb + x * pool + px;
                                float v = s.out[(long)at * opad + c];
                                if (v > top) { top = v; best = at; }
                            }
                        tgt[(y * w + x) * a + c] = relu(top);
                        idx[(y * w + x) * a + c] = best;
                    }
            pad_copy(s.padM[l], h, w, k, n->C[l], q->MIX[l] + rows(q, t, b) * hw * n->C[l], n->C[l], n->C[l]);
            conv(s.padM[l], n->C[l], n->C[l], h, w, k, n->pred_w[l], n->pred_b[l], opad, s.out2);
            float *upp = q->UPP[l] + rows(q, t, b) * hw * a;
            float *e = q->G[l] + rows(q, t, b) * hw * ld;
            double sum = 0.0;
            for (int p = 0; p < hw; p++)
                for (int c = 0; c < a; c++) {
                    float u = relu(s.out2[(long)p * opad + c]);
                    float d = tgt[p * a + c] - u;
                    upp[p * a + c] = u;
                    e[(long)p * ld + c] = relu(d);
                    e[(long)p * ld + a + c] = relu(-d);
                    sum += fabsf(d);
                }
            q->layer_errors[((long)b * T + t) * L + l] = (float)(sum / (2.0 * a * hw));
        }
    }
    return 0;
}

/* Eq 9, 10 at layer l of step t -> t + 1 from its gates' pre-activations z (B, h, w, 4 N C; NULL: the
 * convolution here), and the DeConv of R_l(t + 1) into layer l - 1's gate input. */
int lt_seq_layer(lt_seq *q, int t, int l, const float *z) {
    const lt_net *n = &q->net;
    seq_scratch_t s;
    seq_layout(q, &s);
    const int B = q->B, N = n->N, k = n->k, h = n->h[l], w = n->w[l], hw = h * w, C = n->C[l], nc = N * C;
    const int ld = gate_in_channels(n, l), four = 4 * nc;
    const float it = n->inv_tau[l];
    const int exact = n->exact[l], leak_cell = n->leak_cell && !exact;
    for (int b = 0; b < B; b++) {
        const float *zb;
        int ldz = four;
        if (z) {
            zb = z + (long)b * hw * four;
        } else {
            pad_copy(s.padG[l], h, w, k, ld, q->G[l] + rows(q, t, b) * hw * ld, ld, ld);
            conv(s.padG[l], ld, ld, h, w, k, n->gate_w[l], n->gate_b[l], round8(four), s.out);
            zb = s.out;
            ldz = round8(four);
        }
        float *sig = q->SIG[l] + rows(q, t, b) * hw * four;
        const long flat = (long)hw * nc;
        if (ldz == four) {
            for (long i = 0; i < (long)hw * four; i++) sig[i] = sigmoid(zb[i]);
        } else {
            for (int p = 0; p < hw; p++)
                for (int j = 0; j < four; j++) sig[(long)p * four + j] = sigmoid(zb[(long)p * ldz + j]);
        }
        const float *c_old = q->CELL[l] + rows(q, t, b) * flat, *u_old = q->UNIT[l] + rows(q, t, b) * flat;
        float *units = q->UNIT[l] + rows(q, t + 1, b) * flat, *cells = q->CELL[l] + rows(q, t + 1, b) * flat;
        float *ct = q->CT[l] + rows(q, t, b) * flat;
        if (leak_cell) seq_lstm(sig, hw, nc, it, c_old, u_old, cells, units, ct, 1, exact);
        else if (exact) seq_lstm(sig, hw, nc, it, c_old, u_old, cells, units, ct, 0, 1);
        else seq_lstm(sig, hw, nc, it, c_old, u_old, cells, units, ct, 0, 0);
        const float *a = q->attention + (((long)b * q->T + t) * n->L + l) * N;
        float *mixed = q->MIX[l] + rows(q, t + 1, b) * hw * C;
        for (int p = 0; p < hw; p++) {
            float *m = mixed + (long)p * C;
            const float *u = units + (long)p * nc;
            for (int c = 0; c < C; c++) m[c] = 0.0f;
            for (int d = 0; d < N; d++)
                axpy(m, a[d], u + d * C, C);
        }
        if (l > 0) { /* DeConv(R_l(t + 1)) into layer l - 1's gate input at step t */
            int hd = n->h[l - 1], wd = n->w[l - 1], Cd = n->C[l - 1], ldd = gate_in_channels(n, l - 1), pool = n->pool;
            const float *wt = n->deconv_w[l - 1], *bias = n->deconv_b[l - 1];
            float *g = q->G[l - 1] + rows(q, t, b) * hd * wd * ldd + 2 * n->A[l - 1] + Cd;
            for (int y = 0; y < hd; y++)
                for (int x = 0; x < wd; x++) {
                    float *dst = g + ((long)y * wd + x) * ldd;
                    const float *src = mixed + ((y / pool) * w + x / pool) * C;
                    const float *wk = wt + (long)((y % pool) * pool + x % pool) * C * Cd;
                    for (int o = 0; o < Cd; o++) dst[o] = bias[o];
                    for (int c = 0; c < C; c++)
                        axpy(dst, src[c], wk + c * Cd, Cd);
                }
        }
    }
    return 0;
}

/* Eq 7 at the bottom: the prediction of frame t + 1 from R_1(t + 1). */
int lt_seq_pixel(lt_seq *q, int t) {
    const lt_net *n = &q->net;
    seq_scratch_t s;
    seq_layout(q, &s);
    const int B = q->B, T = q->T, k = n->k, H = n->h[0], W = n->w[0], HW = H * W, A0 = n->A[0], C = n->C[0];
    const int opad = round8(A0);
    for (int b = 0; b < B; b++) {
        pad_copy(s.padM[0], H, W, k, C, q->MIX[0] + rows(q, t + 1, b) * HW * C, C, C);
        conv(s.padM[0], C, C, H, W, k, n->pred_w[0], n->pred_b[0], opad, s.out);
        const float *frame = q->frames + ((long)b * T + t) * A0 * HW;
        float *logit = q->LOGIT + rows(q, t, b) * HW * A0;
        float *pred = q->predictions + ((long)b * T + t + 1) * A0 * HW;
        for (int p = 0; p < HW; p++)
            for (int c = 0; c < A0; c++) {
                float v = s.out[(long)p * opad + c];
                logit[p * A0 + c] = v;
                pred[c * HW + p] = n->head == 1 ? sigmoid(v + 2.0f * n->last_logit * frame[c * HW + p] - n->last_logit)
                                                : (v < 0.0f ? 0.0f : (v > 1.0f ? 1.0f : v));
            }
    }
    return 0;
}

static void to_nchw(float *dst, const float *src, int channels, int hw) {
    for (int j = 0; j < channels; j++)
        for (int p = 0; p < hw; p++) dst[j * hw + p] = src[(long)p * channels + j];
}

static void from_nchw(float *dst, const float *src, int channels, int hw) {
    for (int j = 0; j < channels; j++)
        for (int p = 0; p < hw; p++) dst[(long)p * channels + j] = src[j * hw + p];
}

/* The state S_{T-1} (from_grads = 0) or the gradients of S_0 (1), as the model's NCHW tensors. */
int lt_seq_state_out(const lt_seq *q, int from_grads, float *const *out) {
    const lt_net *n = &q->net;
    const int L = n->L, N = n->N, B = q->B, T = q->T;
    for (int b = 0; b < B; b++) {
        for (int l = 0; l < L; l++) {
            int hw = n->h[l] * n->w[l], nc = N * n->C[l], C = n->C[l];
            const float *u, *c, *m;
            if (from_grads) {
                u = q->dU[q->cur][l] + (long)b * hw * nc;
                c = q->dC[q->cur][l] + (long)b * hw * nc;
                m = q->dM[q->cur][l] + (long)b * hw * C;
            } else {
                u = q->UNIT[l] + rows(q, T - 1, b) * hw * nc;
                c = q->CELL[l] + rows(q, T - 1, b) * hw * nc;
                m = q->MIX[l] + rows(q, T - 1, b) * hw * C;
            }
            to_nchw(out[l] + (long)b * nc * hw, u, nc, hw);
            to_nchw(out[L + l] + (long)b * nc * hw, c, nc, hw);
            to_nchw(out[2 * L + l] + (long)b * C * hw, m, C, hw);
        }
        int HW = n->h[0] * n->w[0], A0 = n->A[0];
        if (from_grads) to_nchw(out[3 * L] + (long)b * A0 * HW, q->dP[q->cur] + (long)b * HW * A0, A0, HW);
        else
            memcpy(out[3 * L] + (long)b * A0 * HW, q->predictions + ((long)b * T + T - 1) * A0 * HW,
                   sizeof(float) * A0 * HW);
    }
    return 0;
}

/* The backward starts from the final state's gradients (NCHW; a NULL entry is zero). */
int lt_seq_back_init(lt_seq *q, const float *const *grad_final) {
    const lt_net *n = &q->net;
    const int L = n->L, N = n->N, B = q->B;
    q->cur = 0;
    for (int l = 0; l < L; l++) {
        int hw = n->h[l] * n->w[l], nc = N * n->C[l], C = n->C[l];
        float *sets[3] = {q->dU[0][l], q->dC[0][l], q->dM[0][l]};
        const float *given[3] = {grad_final[l], grad_final[L + l], grad_final[2 * L + l]};
        int channels[3] = {nc, nc, C};
        for (int i = 0; i < 3; i++)
            for (int b = 0; b < B; b++) {
                float *dst = sets[i] + (long)b * hw * channels[i];
                if (given[i]) from_nchw(dst, given[i] + (long)b * hw * channels[i], channels[i], hw);
                else memset(dst, 0, sizeof(float) * hw * channels[i]);
            }
    }
    int HW = n->h[0] * n->w[0], A0 = n->A[0];
    for (int b = 0; b < B; b++) {
        float *dst = q->dP[0] + (long)b * HW * A0;
        if (grad_final[3 * L]) from_nchw(dst, grad_final[3 * L] + (long)b * HW * A0, A0, HW);
        else memset(dst, 0, sizeof(float) * HW * A0);
    }
    for (int l = 0; l < L; l++) q->grad_tau[l] = 0.0;
    return 0;
}

/* Undo Eq 7 at the bottom for step t: S_{t+1}'s prediction gradient into R_1(t + 1)'s. */
int lt_seq_back_pixel(lt_seq *q, int t) {
    const lt_net *n = &q->net;
    seq_scratch_t s;
    seq_layout(q, &s);
    const int B = q->B, T = q->T, k = n->k, H = n->h[0], W = n->w[0], HW = H * W, A0 = n->A[0], C = n->C[0];
    const int opad = round8(A0), R = q->cur;
    for (int b = 0; b < B; b++) {
        const float *dp = q->dP[R] + (long)b * HW * A0, *logit = q->LOGIT + rows(q, t, b) * HW * A0;
        const float *pred = q->predictions + ((long)b * T + t + 1) * A0 * HW;
        for (int p = 0; p < HW; p++)
            for (int c = 0; c < opad; c++) {
                float g = 0.0f;
                if (c < A0) {
                    float v = logit[p * A0 + c], y = pred[c * HW + p];
                    g = n->head == 1 ? dp[p * A0 + c] * y * (1.0f - y)
                                     : ((v >= 0.0f && v <= 1.0f) ? dp[p * A0 + c] : 0.0f);
                }
                s.dlogit[(long)p * opad + c] = g;
            }
        pad_copy(s.padM[0], H, W, k, C, q->MIX[0] + rows(q, t + 1, b) * HW * C, C, C);
        conv_weight_grad(s.padM[0], C, C, H, W, k, s.dlogit, opad, opad, q->g_pred_w[0], q->g_pred_b[0]);
        pad_copy(s.padDlogit, H, W, k, A0, s.dlogit, opad, A0);
        int cpad = round8(C);
        conv(s.padDlogit, A0, A0, H, W, k, q->pred_wt[0], 0, cpad, s.grad_in);
        float *dm = q->dM[R][0] + (long)b * HW * C;
        for (int p = 0; p < HW; p++)
            for (int c = 0; c < C; c++) dm[p * C + c] += s.grad_in[(long)p * cpad + c];
    }
    return 0;
}

/* Undo Eq 9's DeConv input, R_l(t) and E_l(t) of layer l's gate input gradient dg (B, h, w, ldg). */
static void gate_input_back(lt_seq *q, int t, int l, int b, const float *dg, int ldg) {
    const lt_net *n = &q->net;
    const int R = q->cur, P = 1 - q->cur, h = n->h[l], w = n->w[l], hw = h * w, A = n->A[l], C = n->C[l];
    float *de = q->dE[l] + (long)b * hw * 2 * A, *dm = q->dM[P][l] + (long)b * hw * C;
    for (int p = 0; p < hw; p++) {
        memcpy(de + (long)p * 2 * A, dg + (long)p * ldg, sizeof(float) * 2 * A);
        memcpy(dm + (long)p * C, dg + (long)p * ldg + 2 * A, sizeof(float) * C);
    }
    if (l + 1 >= n->L) return;
    int wu = n->w[l + 1], Cu = n->C[l + 1], pool = n->pool;
    const float *wt = n->deconv_w[l], *up = q->MIX[l + 1] + rows(q, t + 1, b) * n->h[l + 1] * wu * Cu;
    float *dup = q->dM[R][l + 1] + (long)b * n->h[l + 1] * wu * Cu, *gw = q->g_deconv_w[l], *gb = q->g_deconv_b[l];
    for (int y = 0; y < h; y++)
        for (int x = 0; x < w; x++) {
            const float *dd = dg + ((long)y * w + x) * ldg + 2 * A + C;
            long q_at = (long)((y / pool) * wu + x / pool) * Cu, tap = (long)((y % pool) * pool + x % pool) * Cu * C;
            for (int o = 0; o < C; o++) gb[o] += dd[o];
            for (int c = 0; c < Cu; c++) {
                float acc = 0.0f, v = up[q_at + c];
                const float *wk = wt + tap + (long)c * C;
                float *gk = gw + tap + (long)c * C;
                for (int o = 0; o < C; o++) acc += dd[o] * wk[o];
                axpy(gk, v, dd, C);
                dup[q_at + c] += acc;
            }
        }
}

/* Undo Eq 10, 9 at layer l of step t -> t + 1: the gates' pre-activation gradients (into DZ for a lib layer,
 * whose gate input gradient the caller then hands to lt_seq_back_gate_input; here otherwise), and S_t's
 * unit and cell gradients. */
int lt_seq_back_layer(lt_seq *q, int t, int l) {
    const lt_net *n = &q->net;
    seq_scratch_t s;
    seq_layout(q, &s);
    const int B = q->B, N = n->N, k = n->k, h = n->h[l], w = n->w[l], hw = h * w, C = n->C[l], nc = N * C;
    const int four = 4 * nc, R = q->cur, P = 1 - q->cur, ld = gate_in_channels(n, l);
    const float it = n->inv_tau[l];
    const int exact = n->exact[l], leak_cell = n->leak_cell && !exact;
    double tau = 0.0;
    for (int b = 0; b < B; b++) {
        const float *a = q->attention + (((long)b * q->T + t) * n->L + l) * N;
        const float *dm = q->dM[R][l] + (long)b * hw * C, *du = q->dU[R][l] + (long)b * hw * nc;
        const float *dc = q->dC[R][l] + (long)b * hw * nc;
        const float *sig = q->SIG[l] + rows(q, t, b) * hw * four;
        const float *unit_new = q->UNIT[l] + rows(q, t + 1, b) * hw * nc;
        const float *unit_old = q->UNIT[l] + rows(q, t, b) * hw * nc;
        const float *cell_old = q->CELL[l] + rows(q, t, b) * hw * nc;
        float *du_prev = q->dU[P][l] + (long)b * hw * nc, *dc_prev = q->dC[P][l] + (long)b * hw * nc;
        int ldz = q->lib[l] ? four : round8(four);
        float *dz = q->lib[l] ? q->DZ[l] + rows(q, t, b) * hw * four : s.dz;
        if (q->grad_attention) {
            float *ga = q->grad_attention + (((long)b * q->T + t) * n->L + l) * N;
            for (int d = 0; d < N; d++) {
                double acc = 0.0;
                for (int p = 0; p < hw; p++)
                    for (int c = 0; c < C; c++) acc += unit_new[(long)p * nc + d * C + c] * dm[(long)p * C + c];
                ga[d] = (float)acc;
            }
        }
        const long flat = (long)hw * nc;
        const float *ct = q->CT[l] + rows(q, t, b) * flat;
        float *gu = s.gu;
        for (int p = 0; p < hw; p++) /* Eq 10: unit d gets a_d of R_l's gradient */
            for (int d = 0; d < N; d++) {
                const float *m = dm + (long)p * C, *u = du + (long)p * nc + d * C;
                float *g = gu + (long)p * nc + d * C;
                memcpy(g, u, sizeof(float) * C);
                axpy(g, a[d], m, C);
            }
        if (q->learn_tau) /* d/d(1 / tau) of Eq 9's lerp(s) */
            for (int p = 0; p < hw; p++)
                for (int j = 0; j < nc; j++) {
                    long e = (long)p * nc + j;
                    const float *g = sig + (long)p * four;
                    if (!exact) tau += (double)gu[e] * (g[2 * nc + j] * ct[e] - unit_old[e]);
                    if (leak_cell) {
                        float gc = dc[e] + gu[e] * it * g[2 * nc + j] * (1.0f - ct[e] * ct[e]);
                        float updated = g[nc + j] * cell_old[e] + g[j] * (2.0f * g[3 * nc + j] - 1.0f);
                        tau += (double)gc * (updated - cell_old[e]);
                    }
                }
        if (leak_cell) seq_lstm_back(sig, hw, nc, it, cell_old, ct, gu, dc, dz, ldz, du_prev, dc_prev, 1, exact);
        else if (exact) seq_lstm_back(sig, hw, nc, it, cell_old, ct, gu, dc, dz, ldz, du_prev, dc_prev, 0, 1);
        else seq_lstm_back(sig, hw, nc, it, cell_old, ct, gu, dc, dz, ldz, du_prev, dc_prev, 0, 0);
        if (!q->lib[l]) { /* the gate convolution is done here: its weight and input gradients */
            int opad = round8(four), cpad = round8(ld);
            for (int p = 0; p < hw; p++)
                for (int j = four; j < opad; j++) s.dz[(long)p * opad + j] = 0.0f;
            pad_copy(s.padG[l], h, w, k, ld, q->G[l] + rows(q, t, b) * hw * ld, ld, ld);
            conv_weight_grad(s.padG[l], ld, ld, h, w, k, s.dz, opad, opad, q->g_gate_w[l], q->g_gate_b[l]);
            pad_copy(s.padDz[l], h, w, k, four, s.dz, opad, four);
            conv(s.padDz[l], four, four, h, w, k, q->gate_wt[l], 0, cpad, s.grad_in);
            gate_input_back(q, t, l, b, s.grad_in, cpad);
        }
    }
    q->grad_tau[l] += tau;
    return 0;
}

/* A lib layer's gate input gradient (B, h, w, Cin), from torch's convolution of DZ's step t. */
int lt_seq_back_gate_input(lt_seq *q, int t, int l, const float *dg) {
    const lt_net *n = &q->net;
    const int hw = n->h[l] * n->w[l], ld = gate_in_channels(n, l);
    for (int b = 0; b < q->B; b++) gate_input_back(q, t, l, b, dg + (long)b * hw * ld, ld);
    return 0;
}

/* After every layer of step t is undone: S_t's gradients become the current set, its prediction's zero. */
int lt_seq_back_swap(lt_seq *q) {
    const lt_net *n = &q->net;
    q->cur = 1 - q->cur;
    memset(q->dP[q->cur], 0, sizeof(float) * q->B * n->A[0] * n->h[0] * n->w[0]);
    return 0;
}

/* Undo Eq 6-8 at step t and its loss terms; the gradients of S_t's mixed and prediction grow. */
int lt_seq_back_bottom_up(lt_seq *q, int t) {
    const lt_net *n = &q->net;
    seq_scratch_t s;
    seq_layout(q, &s);
    const int L = n->L, B = q->B, T = q->T, k = n->k, R = q->cur;
    if (t == T - 1) /* the last step has no gates: nothing flowed into its errors yet */
        for (int l = 0; l < L; l++) memset(q->dE[l], 0, sizeof(float) * B * n->h[l] * n->w[l] * 2 * n->A[l]);
    for (int b = 0; b < B; b++) {
        for (int l = L - 1; l >= 0; l--) {
            int h = n->h[l], w = n->w[l], hw = h * w, A = n->A[l], ld = gate_in_channels(n, l);
            const float *e = q->G[l] + rows(q, t, b) * hw * ld;
            float *de = q->dE[l] + (long)b * hw * 2 * A;
            float numel = 2.0f * A * hw;
            float gle = q->grad_layer_errors ? q->grad_layer_errors[((long)b * T + t) * L + l] / numel : 0.0f;
            if (l == 0) {
                float gsq = q->grad_squared ? q->grad_squared[(long)b * T + t] * (4.0f / numel) : 0.0f;
                float *dp = q->dP[R] + (long)b * hw * A;
                const float *gp = q->grad_predictions ? q->grad_predictions + ((long)b * T + t) * A * hw : 0;
                for (int p = 0; p < hw; p++)
                    for (int c = 0; c < A; c++) {
                        float pos = e[(long)p * ld + c], neg = e[(long)p * ld + A + c];
                        float g_pos = de[(long)p * 2 * A + c] + gle + pos * gsq;
                        float g_neg = de[(long)p * 2 * A + A + c] + gle + neg * gsq;
                        float g = (neg > 0.0f ? g_neg : 0.0f) - (pos > 0.0f ? g_pos : 0.0f);
                        dp[p * A + c] += g + (gp ? gp[c * hw + p] : 0.0f);
                    }
                continue;
            }
            int hb = n->h[l - 1], wb = n->w[l - 1], Ab = n->A[l - 1], ldb = gate_in_channels(n, l - 1);
            int apad = round8(A), C = n->C[l];
            const float *tgt = q->TGT[l] + rows(q, t, b) * hw * A, *upp = q->UPP[l] + rows(q, t, b) * hw * A;
            const int32_t *idx = q->IDX[l] + rows(q, t, b) * hw * A;
            memset(s.dpre, 0, sizeof(float) * hb * wb * apad);
            for (int p = 0; p < hw; p++)
                for (int c = 0; c < apad; c++) {
                    float gu = 0.0f;
                    if (c < A) {
                        float pos = e[(long)p * ld + c], neg = e[(long)p * ld + A + c];
                        float gt = (pos > 0.0f ? de[(long)p * 2 * A + c] : 0.0f) -
                                   (neg > 0.0f ? de[(long)p * 2 * A + A + c] : 0.0f);
                        gu = -gt;
                        if (q->grad_layer_errors) {
                            float d = neg - pos, term = (d > 0.0f ? 1.0f : (d < 0.0f ? -1.0f : 0.0f)) * gle;
                            gu += term;
                            if (!q->detach) gt -= term;
                        }
                        gu = upp[p * A + c] > 0.0f ? gu : 0.0f;
                        if (tgt[p * A + c] > 0.0f) s.dpre[(long)idx[p * A + c] * apad + c] += gt;
                    }
                    s.dupp[(long)p * apad + c] = gu;
                }
            /* X^_l = ReLU(Conv(R_l(t))): into R_l(t)'s gradient and the prediction convolution's */
            int cpad = round8(C);
            pad_copy(s.padM[l], h, w, k, C, q->MIX[l] + rows(q, t, b) * hw * C, C, C);
            conv_weight_grad(s.padM[l], C, C, h, w, k, s.dupp, apad, apad, q->g_pred_w[l], q->g_pred_b[l]);
            pad_copy(s.padDupp[l], h, w, k, A, s.dupp, apad, A);
            conv(s.padDupp[l], A, A, h, w, k, q->pred_wt[l], 0, cpad, s.grad_in);
            float *dm = q->dM[R][l] + (long)b * hw * C;
            for (int p = 0; p < hw; p++)
                for (int c = 0; c < C; c++) dm[p * C + c] += s.grad_in[(long)p * cpad + c];
            /* X_l = ReLU(MaxPool(Conv(E_{l-1}(t)))): into E_{l-1}(t)'s gradient and the target convolution's */
            int epad = round8(2 * Ab);
            pad_copy(s.padE[l - 1], hb, wb, k, 2 * Ab, q->G[l - 1] + rows(q, t, b) * hb * wb * ldb, ldb, 2 * Ab);
            conv_weight_grad(s.padE[l - 1], 2 * Ab, 2 * Ab, hb, wb, k, s.dpre, apad, apad, q->g_target_w[l],
                             q->g_target_b[l]);
            pad_copy(s.padDpre[l], hb, wb, k, A, s.dpre, apad, A);
            conv(s.padDpre[l], A, A, hb, wb, k, q->target_wt[l], 0, epad, s.grad_in);
            float *deb = q->dE[l - 1] + (long)b * hb * wb * 2 * Ab;
            for (int p = 0; p < hb * wb; p++)
                for (int c = 0; c < 2 * Ab; c++) deb[(long)p * 2 * Ab + c] += s.grad_in[(long)p * epad + c];
        }
    }
    return 0;
}

/* ============================================================================================================
 * The online step: the sequence forward above over one sample and one step (every convolution done here),
 * its buffers in the step's scratch: lt_seq's history rows for t = 0, 1, then lt_seq's own scratch. */

static long step_layout(const lt_net *n, lt_seq *q, float **attention) {
    float *base = n->scratch;
    long at = 0;
    memset(q, 0, sizeof *q);
    q->net = *n;
    q->B = 1;
    q->T = 2;
    for (int l = 0; l < n->L; l++) {
        long hw = (long)n->h[l] * n->w[l], nc = (long)n->N * n->C[l];
        TAKE(q->G[l], 2 * hw * gate_in_channels(n, l));
        TAKE(q->SIG[l], hw * 4 * nc);
        TAKE(q->CT[l], hw * nc);
        TAKE(q->CELL[l], 2 * hw * nc);
        TAKE(q->UNIT[l], 2 * hw * nc);
        TAKE(q->MIX[l], 2 * hw * n->C[l]);
        TAKE(q->TGT[l], 2 * hw * n->A[l]);
        TAKE(q->UPP[l], 2 * hw * n->A[l]);
        float *idx;
        TAKE(idx, 2 * hw * n->A[l]);
        q->IDX[l] = (int32_t *)idx;
    }
    long frame = (long)n->A[0] * n->h[0] * n->w[0];
    TAKE(q->LOGIT, frame);
    TAKE(q->predictions, 2 * frame);
    TAKE(q->layer_errors, 2 * n->L);
    TAKE(q->squared, 2);
    TAKE(*attention, (long)n->L * n->N);
    q->scratch = base ? base + at : 0;
    return at + lt_seq_scratch_floats(q);
}

long lt_scratch_floats(const lt_net *n) {
    lt_seq q;
    float *attention;
    lt_net sizing = *n;
    sizing.scratch = 0;
    return step_layout(&sizing, &q, &attention);
}

/* frame (A_0, H, W); action (A); in: the 3L + 1 state tensors; out: the new state's 3L + 1 tensors
 * concatenated in the same order; prediction_out (A_0, H, W): a copy of the new state's prediction; attention_out
 * (L, N) or NULL. Returns 0. */
int lt_step(const lt_net *n, const float *frame, const float *action, const float *const *in, float *out,
            float *prediction_out, float *attention_out) {
    lt_seq q;
    float *attention;
    step_layout(n, &q, &attention);
    const int L = n->L, N = n->N;
    for (int l = 0; l < L; l++) { /* Eq 5: attention per layer over the units, from the scaled action */
        float *a = attention + l * N;
        if (!n->use_action) {
            for (int d = 0; d < N; d++) a[d] = 1.0f / N;
            continue;
        }
        float top = -INFINITY, total = 0.0f;
        for (int d = 0; d < N; d++) {
            int j = l * N + d;
            float score = n->att_b[j];
            for (int i = 0; i < n->action_dim; i++)
                score += n->att_w[j * n->action_dim + i] * (action[i] * n->action_scale);
            a[d] = score;
            top = score > top ? score : top;
        }
        for (int d = 0; d < N; d++) total += (a[d] = expf(a[d] - top));
        for (int d = 0; d < N; d++) a[d] /= total;
    }
    if (attention_out) memcpy(attention_out, attention, sizeof(float) * L * N);
    q.frames = frame; /* sample 0, step 0 */
    q.attention = attention;
    lt_seq_init(&q, in);
    lt_seq_bottom_up(&q, 0);
    for (int l = L - 1; l >= 0; l--) lt_seq_layer(&q, 0, l, 0);
    lt_seq_pixel(&q, 0);
    float *parts[3 * LT_MAXL + 1];
    float *at = out;
    for (int part = 0; part < 3; part++)
        for (int l = 0; l < L; l++) {
            parts[part * L + l] = at;
            at += (long)n->h[l] * n->w[l] * n->C[l] * (part < 2 ? N : 1);
        }
    parts[3 * L] = at;
    lt_seq_state_out(&q, 0, parts);
    memcpy(prediction_out, at, sizeof(float) * n->A[0] * n->h[0] * n->w[0]);
    return 0;
}
