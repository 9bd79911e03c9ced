/* Laser-stripe peaks per image column in one streaming pass: the C twin of peaks.py (same rules).
 *
 * Pass 1 streams the frame row by row (contiguous, vectorised by the compiler) into the maximum of
 * each block of 4 rows (16-bit, so the later passes vectorise in one lane width). Pass 2 finds each
 * column's brightest block, then the peak row inside it; pass 3 the brightest block outside the stripe's
 * window (a rival stripe); pass 4 fits each column's window: background = darker window end, CoG,
 * three-point log-parabola, widths, quality.
 * Built by stripeline/edge/laser/native.py with the system's gcc; peaks.py is the fallback.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#define BLOCK 4

/* log of every grey level: window values are whole numbers, so the fits need no logf calls */
static float LOG_TABLE[65536];
static int log_table_ready = 0;

static void init_log_table(void) {
    if (log_table_ready) return;
    LOG_TABLE[0] = logf(1e-3f);
    for (int v = 1; v < 65536; v++) LOG_TABLE[v] = logf((float)v);
    log_table_ready = 1;  /* benign race: every writer stores the same values */
}

static inline float log_signal(float s) { return s > 0.f ? LOG_TABLE[(int)s] : LOG_TABLE[0]; }
static inline float log_raw(float v) { return v > 1.f ? LOG_TABLE[(int)v] : 0.f; }

typedef struct {
    int k;                  /* half window */
    float min_level;        /* in the image's grey units */
    float max_sigma;
    float reflection_ratio;
    float gauss_max_sigma;
    int double_mode;        /* 0 reject, 1 keep lower row, 2 keep higher row */
    float saturation;
} sl_params;

/* Fit the window round row p of column c; returns 1 if the stripe is clean (contrast, width). */
#define DEFINE_FIT(NAME, T)                                                                           \
static int NAME(const T *img, int h, int stride, int c, int p, const sl_params *q,                    \
                float *pos, float *contrast_out, float *background_out) {                             \
    int k = q->k;                                                                                       \
    float win[64];                                                                                      \
    if (p < k) p = k;                                                                                   \
    if (p > h - 1 - k) p = h - 1 - k;                                                                   \
    float peak = 0.f;                                                                                   \
    for (int j = 0; j <= 2 * k; j++) {                                                                  \
        win[j] = (float)img[(size_t)(p - k + j) * stride + c];                                          \
        if (win[j] > peak) peak = win[j];                                                               \
    }                                                                                                   \
    float bg = win[0] < win[2 * k] ? win[0] : win[2 * k];                                               \
    float total = 0.f, m1 = 0.f, m2 = 0.f;                                                              \
    for (int j = 0; j <= 2 * k; j++) {                                                                  \
        float s = win[j] - bg;                                                                          \
        if (s < 0.f) s = 0.f;                                                                           \
        float o = (float)(j - k);                                                                       \
        total += s; m1 += s * o; m2 += s * o * o;                                                       \
    }                                                                                                   \
    float contrast = peak - bg;                                                                         \
    *contrast_out = contrast;                                                                           \
    *background_out = bg;                                                                               \
    if (!(total > 0.f)) return 0;                                                                       \
    float cog = m1 / total;                                                                             \
    float sigma2 = m2 / total - cog * cog;                                                              \
    float sa = win[k - 1] - bg, sb = win[k] - bg, sc = win[k + 1] - bg;                                 \
    float la = log_signal(sa), lb = log_signal(sb), lc = log_signal(sc);                                \
    float denom = la - 2.f * lb + lc;                                                                   \
    float gauss = denom != 0.f ? 0.5f * (la - lc) / denom : 0.f;                                        \
    float ra = log_raw(win[k - 1]), rb = log_raw(win[k]), rc = log_raw(win[k + 1]);                     \
    float raw_denom = ra - 2.f * rb + rc;                                                               \
    float width2 = raw_denom < 0.f ? -1.f / raw_denom : sigma2;                                         \
    int use_gauss = denom < 0.f && fabsf(gauss) <= 1.f && win[k] < q->saturation && sa > 0.f &&         \
                    sc > 0.f && sigma2 <= q->gauss_max_sigma * q->gauss_max_sigma;                      \
    *pos = (float)p + (use_gauss ? gauss : cog);                                                        \
    return contrast >= q->min_level && width2 <= q->max_sigma * q->max_sigma;                           \
}

#define DEFINE_PEAKS(NAME, FIT, T)                                                                    \
int NAME(const T *__restrict img, int h, int w, int stride, const sl_params *q, float *__restrict pos,  \
         float *__restrict quality, uint16_t *__restrict colmax, uint16_t *__restrict best,              \
         uint16_t *__restrict lo, uint16_t *__restrict hi, uint16_t *__restrict blocks,                  \
         uint16_t *__restrict rival, uint16_t *__restrict rival_block) {                                 \
    int nb = (h + BLOCK - 1) / BLOCK, k = q->k;                                                         \
    if (k < 1 || 2 * k + 1 > 64 || h < 2 * k + 3) return -1;                                            \
    init_log_table();                                                                                   \
    /* pass 1: maximum of each block of BLOCK rows (four rows read per store), and on the fly the      \
       first block holding each column's maximum; 16-bit lanes throughout so it all vectorises */     \
    for (int c = 0; c < w; c++) { colmax[c] = 0; best[c] = 0; }                                         \
    for (int b = 0; b < nb; b++) {                                                                      \
        int r = b * BLOCK;                                                                              \
        const T *__restrict r0 = img + (size_t)r * stride;                                              \
        const T *__restrict r1 = img + (size_t)(r + 1 < h ? r + 1 : h - 1) * stride;                    \
        const T *__restrict r2 = img + (size_t)(r + 2 < h ? r + 2 : h - 1) * stride;                    \
        const T *__restrict r3 = img + (size_t)(r + 3 < h ? r + 3 : h - 1) * stride;                    \
        uint16_t *__restrict blk = blocks + (size_t)b * w;                                              \
        uint16_t bb = (uint16_t)b;                                                                      \
        for (int c = 0; c < w; c++) {                                                                   \
            T a = r0[c] > r1[c] ? r0[c] : r1[c];                                                        \
            T d = r2[c] > r3[c] ? r2[c] : r3[c];                                                        \
            uint16_t v = a > d ? a : d;                                                                 \
            uint16_t m = colmax[c];                                                                     \
            blk[c] = v;                                                                                 \
            best[c] = v > m ? bb : best[c];                                                             \
            colmax[c] = v > m ? v : m;                                                                  \
        }                                                                                               \
    }                                                                                                   \
    /* the peak row inside that block (middle of equal maxima), and the window's blocks */             \
    for (int c = 0; c < w; c++) {                                                                       \
        int r0 = best[c] * BLOCK, f = -1, l = -1;                                                       \
        for (int r = r0; r < r0 + BLOCK && r < h; r++) {                                                \
            if (img[(size_t)r * stride + c] == colmax[c]) { if (f < 0) f = r; l = r; }                  \
        }                                                                                               \
        int p = f < 0 ? r0 : (f + l) / 2;                                                               \
        if (p < k) p = k;                                                                               \
        if (p > h - 1 - k) p = h - 1 - k;                                                               \
        lo[c] = (uint16_t)((p - k) / BLOCK);                                                            \
        hi[c] = (uint16_t)((p + k) / BLOCK);                                                            \
        rival[c] = 0; rival_block[c] = 0;                                                               \
        pos[c] = (float)p;                                                                              \
    }                                                                                                   \
    /* pass 3: brightest block outside the window: a rival stripe (block-major, 16-bit lanes) */       \
    for (int b = 0; b < nb; b++) {                                                                      \
        const uint16_t *__restrict blk = blocks + (size_t)b * w;                                        \
        uint16_t bb = (uint16_t)b;                                                                      \
        for (int c = 0; c < w; c++) {                                                                   \
            uint16_t v = (bb < lo[c] || bb > hi[c]) ? blk[c] : 0;                                       \
            uint16_t better = v > rival[c];                                                             \
            rival_block[c] = better ? bb : rival_block[c];                                              \
            rival[c] = better ? v : rival[c];                                                           \
        }                                                                                               \
    }                                                                                                   \
    /* pass 4: fit each column's window */                                                              \
    for (int c = 0; c < w; c++) {                                                                       \
        float centre, contrast, bg;                                                                     \
        int p = (int)pos[c];                                                                            \
        int clean = FIT(img, h, stride, c, p, q, &centre, &contrast, &bg);                              \
        float ratio = contrast > 0.f ? ((float)rival[c] - bg) / contrast : 1.f;                         \
        if (ratio < 0.f) ratio = 0.f;                                                                   \
        float strength = contrast / (4.f * q->min_level);                                               \
        if (strength > 1.f) strength = 1.f;                                                             \
        if (clean && ratio <= q->reflection_ratio) {                                                    \
            pos[c] = centre;                                                                            \
            quality[c] = (1.f - ratio) * strength;                                                      \
        } else if (clean && q->double_mode != 0) {                                                      \
            /* double stripe: the rival's own peak row inside its block, then its fit */                \
            int b0 = rival_block[c] * BLOCK, top = b0;                                                  \
            T bv = 0;                                                                                   \
            for (int r = b0; r < b0 + BLOCK && r < h; r++) {                                            \
                T v = img[(size_t)r * stride + c];                                                      \
                if (v > bv) { bv = v; top = r; }                                                        \
            }                                                                                           \
            float other, ocontrast, obg;                                                                \
            int oclean = FIT(img, h, stride, c, top, q, &other, &ocontrast, &obg);                      \
            int take = oclean && (q->double_mode == 1 ? other < centre : other > centre);              \
            float kept = take ? ocontrast : contrast;                                                   \
            float s2 = kept / (4.f * q->min_level);                                                     \
            pos[c] = take ? other : centre;                                                             \
            quality[c] = 0.5f * (s2 > 1.f ? 1.f : s2);                                                  \
        } else {                                                                                        \
            pos[c] = NAN;                                                                               \
            quality[c] = 0.f;                                                                           \
        }                                                                                               \
    }                                                                                                   \
    return 0;                                                                                           \
}

DEFINE_FIT(fit_u8, uint8_t)
DEFINE_FIT(fit_u16, uint16_t)
DEFINE_PEAKS(sl_peaks_u8, fit_u8, uint8_t)
DEFINE_PEAKS(sl_peaks_u16, fit_u16, uint16_t)

/* n frames of one stack in one call (frame_stride elements apart): pos and quality are (n, w) */
#define DEFINE_BATCH(NAME, ONE, T)                                                                    \
int NAME(const T *img, int n, int h, int w, int stride, long frame_stride, const sl_params *q,        \
         float *pos, float *quality, uint16_t *colmax, uint16_t *best, uint16_t *lo, uint16_t *hi,    \
         uint16_t *blocks, uint16_t *rival, uint16_t *rival_block) {                                  \
    for (int i = 0; i < n; i++) {                                                                     \
        int status = ONE(img + (size_t)i * frame_stride, h, w, stride, q, pos + (size_t)i * w,        \
                         quality + (size_t)i * w, colmax, best, lo, hi, blocks, rival, rival_block);  \
        if (status != 0) return status;                                                               \
    }                                                                                                 \
    return 0;                                                                                         \
}

DEFINE_BATCH(sl_peaks_batch_u8, sl_peaks_u8, uint8_t)
DEFINE_BATCH(sl_peaks_batch_u16, sl_peaks_u16, uint16_t)
