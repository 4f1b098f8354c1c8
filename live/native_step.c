/* MT-AFA-PredNet's online step (model/mtafa.py `step`, batch 1, no graph) written out in C: the same
 * equations as model/fused.py `step_once`, in a few dozen loops instead of ~90 torch operators, whose fixed
 * costs (2-5 us each on 8x12, 4x6 and 2x3 maps) are most of the traced step's time. live/native.py compiles
 * it with the system's C compiler, prepares the weights in the layouts below and checks it against the eager
 * step before the control loop uses it.
 *
 * Layout. The state arrives and leaves as the model's tensors (NCHW, batch 1, in `flatten_state`'s order:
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
#define LT_MAXN 64
#define LT_ABI 2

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

/* Scratch: per layer the padded gate input, the units, cells and mixed in HWC; one padded buffer for the
 * bottom layer's new mixed; one convolution output as large as the largest; the targets. */
typedef struct {
    float *gate_in[LT_MAXL], *units[LT_MAXL], *cells[LT_MAXL], *mixed[LT_MAXL];
    float *mixed_pad, *conv_out, *targets;
} scratch_t;

static long layout(const lt_net *n, scratch_t *s) {
    scratch_t sizing;
    float *base = n->scratch;
    long at = 0, conv = 0, most = 0;
    if (!s) s = &sizing;
#define TAKE(ptr, count) do { (ptr) = base ? base + at : 0; at += ((count) + 7) / 8 * 8; } while (0)
    for (int l = 0; l < n->L; l++) {
        long hw = (long)n->h[l] * n->w[l], nc = (long)n->N * n->C[l];
        TAKE(s->gate_in[l], padded_pixels(n, l) * gate_in_channels(n, l));
        TAKE(s->units[l], hw * nc);
        TAKE(s->cells[l], hw * nc);
        TAKE(s->mixed[l], hw * n->C[l]);
        long sizes[4] = {hw * round8(4 * nc), hw * round8(n->A[l]),
                         l > 0 ? (long)n->h[l - 1] * n->w[l - 1] * round8(n->A[l]) : 0, hw * n->A[l]};
        for (int i = 0; i < 3; i++) conv = sizes[i] > conv ? sizes[i] : conv;
        most = sizes[3] > most ? sizes[3] : most;
    }
    TAKE(s->mixed_pad, padded_pixels(n, 0) * n->C[0]);
    TAKE(s->conv_out, conv);
    TAKE(s->targets, most);
#undef TAKE
    return at;
}

long lt_scratch_floats(const lt_net *n) { return layout(n, 0); }

/* out[p][o] = bias[o] + sum_{ky, kx, c} in[(y + ky) wp + x + kx][c] w[ky][kx][c][o] for the h x w pixels p of
 * a zero-bordered input with `ld` floats per pixel (the first `cin` read). Output channels in blocks of up
 * to NB vectors and pixels in pairs, the 2 NB sums held in registers: each weight vector loaded serves two
 * pixels. */
#define CONV_BLOCK(NB)                                                                                          \
    static void conv_block##NB(const float *in, int ld, int cin, int h, int w, int k, const float *wt,          \
                               const float *bias, int opad, int v0, float *out) {                               \
        int wp = w + k - 1;                                                                                     \
        for (int y = 0; y < h; y++) {                                                                           \
            int x = 0;                                                                                          \
            for (; x + 1 < w; x += 2) {                                                                         \
                v8 a0[NB], a1[NB];                                                                              \
                for (int b = 0; b < NB; b++) a0[b] = a1[b] = *(const v8u *)(bias + 8 * (v0 + b));               \
                for (int ky = 0; ky < k; ky++)                                                                  \
                    for (int kx = 0; kx < k; kx++) {                                                            \
                        const float *p0 = in + ((long)(y + ky) * wp + x + kx) * ld, *p1 = p0 + ld;              \
                        const float *wk = wt + (long)(ky * k + kx) * cin * opad + 8 * v0;                       \
                        for (int c = 0; c < cin; c++, wk += opad) {                                             \
                            float u = p0[c], v = p1[c];                                                         \
                            for (int b = 0; b < NB; b++) {                                                      \
                                v8 wv = *(const v8u *)(wk + 8 * b);                                             \
                                a0[b] += u * wv;                                                                \
                                a1[b] += v * wv;                                                                \
                            }                                                                                   \
                        }                                                                                       \
                    }                                                                                           \
                float *o = out + ((long)y * w + x) * opad + 8 * v0;                                             \
                for (int b = 0; b < NB; b++) {                                                                  \
                    *(v8u *)(o + 8 * b) = a0[b];                                                                \
                    *(v8u *)(o + opad + 8 * b) = a1[b];                                                         \
                }                                                                                               \
            }                                                                                                   \
            for (; x < w; x++) {                                                                                \
                v8 acc[NB];                                                                                     \
                for (int b = 0; b < NB; b++) acc[b] = *(const v8u *)(bias + 8 * (v0 + b));                       \
                for (int ky = 0; ky < k; ky++)                                                                  \
                    for (int kx = 0; kx < k; kx++) {                                                            \
                        const float *px = in + ((long)(y + ky) * wp + x + kx) * ld;                             \
                        const float *wk = wt + (long)(ky * k + kx) * cin * opad + 8 * v0;                       \
                        for (int c = 0; c < cin; c++, wk += opad) {                                             \
                            float v = px[c];                                                                    \
                            for (int b = 0; b < NB; b++) acc[b] += v * *(const v8u *)(wk + 8 * b);              \
                        }                                                                                       \
                    }                                                                                           \
                float *o = out + ((long)y * w + x) * opad + 8 * v0;                                             \
                for (int b = 0; b < NB; b++) *(v8u *)(o + 8 * b) = acc[b];                                      \
            }                                                                                                   \
        }                                                                                                       \
    }
CONV_BLOCK(1)
CONV_BLOCK(2)
CONV_BLOCK(3)
CONV_BLOCK(4)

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

/* Eq 9 on one layer's activated gates (hw pixels of opad, blocks i, f, o, sigmoid(2 g) of nc channels): the
 * cells and unit outputs (hw x nc, HWC) in place. Called with constant flags so each form is its own loop. */
static inline __attribute__((always_inline)) void lstm_update(const float *gates, int opad, int hw, int nc,
                                                              float it, float *units, float *cells,
                                                              const int leak_cell, const int exact) {
    for (int p = 0; p < hw; p++) {
        const float *g = gates + (long)p * opad;
        float *u = units + (long)p * nc, *c = cells + (long)p * nc;
        for (int j = 0; j < nc; j++) {
            float cell = g[nc + j] * c[j] + g[j] * (2.0f * g[3 * nc + j] - 1.0f);
            if (leak_cell) cell = c[j] + it * (cell - c[j]);
            float output = g[2 * nc + j] * (2.0f * sigmoid(2.0f * cell) - 1.0f);
            c[j] = cell;
            u[j] = exact ? output : u[j] + it * (output - u[j]);
        }
    }
}

/* The interior of a zero-bordered HWC buffer: pixel (y, x) of an h x w map. */
static inline float *interior(float *pad, int w, int k, int ld, int y, int x) {
    int r = k / 2;
    return pad + ((long)(y + r) * (w + k - 1) + x + r) * ld;
}

/* frame (A_0, H, W); action (A); in: the 3L + 1 state tensors; out: the new state's 3L + 1 tensors
 * concatenated in the same order; prediction_out (A_0, H, W): a copy of the new state's prediction; attention_out
 * (L, N) or NULL. Returns 0. */
int lt_step(const lt_net *n, const float *frame, const float *action, const float *const *in, float *out,
            float *prediction_out, float *attention_out) {
    scratch_t s;
    layout(n, &s);
    const int L = n->L, N = n->N, k = n->k;

    /* Eq 5: attention per layer over the units, from the scaled action. */
    float attention[LT_MAXL * LT_MAXN];
    for (int l = 0; l < L; l++) {
        float *a = attention + l * N;
        if (!n->use_action) {
            for (int d = 0; d < N; d++) a[d] = 1.0f / N;
            continue;
        }
        float top = -INFINITY, total = 0.0f;
        for (int d = 0; d < N; d++) {
            int j = l * N + d;
            float score = n->att_b[j];
            for (int i = 0; i < n->action_dim; i++) score += n->att_w[j * n->action_dim + i] * (action[i] * n->action_scale);
            a[d] = score;
            top = score > top ? score : top;
        }
        for (int d = 0; d < N; d++) total += (a[d] = expf(a[d] - top));
        for (int d = 0; d < N; d++) a[d] /= total;
    }
    if (attention_out) memcpy(attention_out, attention, sizeof(float) * L * N);

    /* The state in: mixed into its gate input's channels (after the errors), units and cells to HWC. */
    const float *prediction_in = in[3 * L];
    for (int l = 0; l < L; l++) {
        int h = n->h[l], w = n->w[l], hw = h * w, nc = N * n->C[l], ld = gate_in_channels(n, l);
        const float *units = in[l], *cells = in[L + l], *mixed = in[2 * L + l];
        for (int j = 0; j < nc; j++)
            for (int p = 0; p < hw; p++) {
                s.units[l][p * nc + j] = units[j * hw + p];
                s.cells[l][p * nc + j] = cells[j * hw + p];
            }
        for (int c = 0; c < n->C[l]; c++)
            for (int y = 0; y < h; y++)
                for (int x = 0; x < w; x++) interior(s.gate_in[l], w, k, ld, y, x)[2 * n->A[l] + c] = mixed[(c * h + y) * w + x];
    }

    /* Bottom-up, Eq 6-8: E_0 from the frame and the stored prediction, then each layer's target and error. */
    {
        int h = n->h[0], w = n->w[0], hw = h * w, a = n->A[0], ld = gate_in_channels(n, 0);
        for (int c = 0; c < a; c++)
            for (int y = 0; y < h; y++)
                for (int x = 0; x < w; x++) {
                    float d = frame[c * hw + y * w + x] - prediction_in[c * hw + y * w + x];
                    float *e = interior(s.gate_in[0], w, k, ld, y, x);
                    e[c] = d > 0 ? d : 0.0f;
                    e[a + c] = d < 0 ? -d : 0.0f;
                }
    }
    for (int l = 1; l < L; l++) {
        int hb = n->h[l - 1], wb = n->w[l - 1], h = n->h[l], w = n->w[l], a = n->A[l], opad = round8(a);
        int ld_below = gate_in_channels(n, l - 1), ld = gate_in_channels(n, l), pool = n->pool;
        conv(s.gate_in[l - 1], ld_below, 2 * n->A[l - 1], hb, wb, k, n->target_w[l], n->target_b[l], opad, s.conv_out);
        for (int y = 0; y < h; y++)
            for (int x = 0; x < w; x++)
                for (int c = 0; c < a; c++) {
                    float top = 0.0f; /* the ReLU after the pooling: the same maximum */
                    for (int py = 0; py < pool; py++)
                        for (int px = 0; px < pool; px++) {
                            float v = s.conv_out[((long)(y * pool + py) * wb + x * pool + px) * opad + c];
                            top = v > top ? v : top;
                        }
                    s.targets[(y * w + x) * a + c] = top;
                }
        /* X^_l from R_l, which sits in the gate input after the errors */
        conv(s.gate_in[l] + 2 * a, ld, n->C[l], h, w, k, n->pred_w[l],
             n->pred_b[l], opad, s.conv_out);
        for (int y = 0; y < h; y++)
            for (int x = 0; x < w; x++) {
                float *e = interior(s.gate_in[l], w, k, ld, y, x);
                for (int c = 0; c < a; c++) {
                    float u = s.conv_out[(y * w + x) * opad + c];
                    float d = s.targets[(y * w + x) * a + c] - (u > 0 ? u : 0.0f);
                    e[c] = d > 0 ? d : 0.0f;
                    e[a + c] = d < 0 ? -d : 0.0f;
                }
            }
    }

    /* Top-down, Eq 9, 10: the top layer first. */
    for (int l = L - 1; l >= 0; l--) {
        int h = n->h[l], w = n->w[l], hw = h * w, C = n->C[l], nc = N * C, ld = gate_in_channels(n, l);
        int opad = round8(4 * nc);
        if (l + 1 < L) { /* DeConv(R_{l+1}(t + 1)), kernel = stride = pool, into the gate input's last channels */
            int pool = n->pool, wu = n->w[l + 1], cu = n->C[l + 1];
            const float *wt = n->deconv_w[l], *bias = n->deconv_b[l], *up = s.mixed[l + 1];
            for (int y = 0; y < h; y++)
                for (int x = 0; x < w; x++) {
                    float *dst = interior(s.gate_in[l], w, k, ld, y, x) + 2 * n->A[l] + C;
                    const float *src = up + ((y / pool) * wu + x / pool) * cu;
                    const float *wk = wt + (long)((y % pool) * pool + x % pool) * cu * C;
                    for (int o = 0; o < C; o++) dst[o] = bias[o];
                    for (int c = 0; c < cu; c++)
                        for (int o = 0; o < C; o++) dst[o] += src[c] * wk[c * C + o];
                }
        }
        float *gates = s.conv_out;
        conv(s.gate_in[l], ld, ld, h, w, k, n->gate_w[l], n->gate_b[l], opad, gates);
        for (long i = 0; i < (long)hw * opad; i++) gates[i] = sigmoid(gates[i]);
        const float it = n->inv_tau[l];
        const int exact = n->exact[l], leak_cell = n->leak_cell && !exact;
        float *units = s.units[l], *cells = s.cells[l];
        if (leak_cell) lstm_update(gates, opad, hw, nc, it, units, cells, 1, exact);
        else if (exact) lstm_update(gates, opad, hw, nc, it, units, cells, 0, 1);
        else lstm_update(gates, opad, hw, nc, it, units, cells, 0, 0);
        /* Eq 10: R_l = sum_d attention_d R^d_l */
        const float *a = attention + l * N;
        for (int p = 0; p < hw; p++) {
            float *m = s.mixed[l] + (long)p * C;
            const float *u = units + (long)p * nc;
            for (int c = 0; c < C; c++) m[c] = 0.0f;
            for (int d = 0; d < N; d++)
                for (int c = 0; c < C; c++) m[c] += a[d] * u[d * C + c];
        }
    }

    /* The state out, and Eq 7's pixel prediction of the next frame. */
    float *at = out;
    for (int part = 0; part < 3; part++)
        for (int l = 0; l < L; l++) {
            int hw = n->h[l] * n->w[l], ch = part < 2 ? N * n->C[l] : n->C[l];
            const float *src = part == 0 ? s.units[l] : part == 1 ? s.cells[l] : s.mixed[l];
            for (int j = 0; j < ch; j++)
                for (int p = 0; p < hw; p++) at[j * hw + p] = src[p * ch + j];
            at += (long)ch * hw;
        }
    {
        int h = n->h[0], w = n->w[0], hw = h * w, C = n->C[0], a = n->A[0], opad = round8(a);
        for (int y = 0; y < h; y++)
            for (int x = 0; x < w; x++) memcpy(interior(s.mixed_pad, w, k, C, y, x), s.mixed[0] + (y * w + x) * C, sizeof(float) * C);
        conv(s.mixed_pad, C, C, h, w, k, n->pred_w[0], n->pred_b[0], opad, s.conv_out);
        for (int c = 0; c < a; c++)
            for (int p = 0; p < hw; p++) {
                float logit = s.conv_out[(long)p * opad + c];
                float v;
                if (n->head == 1) {
                    v = sigmoid(logit + 2.0f * n->last_logit * frame[c * hw + p] - n->last_logit);
                } else {
                    v = logit < 0.0f ? 0.0f : (logit > 1.0f ? 1.0f : logit);
                }
                at[c * hw + p] = v;
            }
        memcpy(prediction_out, at, sizeof(float) * a * hw);
    }
    return 0;
}
