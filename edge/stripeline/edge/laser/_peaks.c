/* Laser-stripe peaks per image column in one streaming pass: the C twin of peaks.py (same rules).
 *
 * Pass 1 streams the frame row by row (contiguous, vectorised by the compiler) into the maximum of
 * each block of 4 rows (16-bit, so the later passes vectorise in one lane width). Pass 2 finds each
 * column's brightest block, then the peak row inside it; pass 3 the brightest block outside the stripe's
 * window (a rival stripe); pass 4 fits all windows column-parallel (gathered into rows, so the
 * arithmetic vectorises): background = darker window end, CoG, three-point log-parabola, widths, quality.
 * Built by stripeline/edge/laser/native.py with the system's gcc; peaks.py is the fallback.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#define BLOCK 4
/* pass 1 asks for the rows this many blocks ahead: the four-row loads alone leave the memory idle part of the time
   (+9 % at 752x480 out of cache; 1 and 4 gain less, 8 nothing) */
#define PF_BLOCKS 2
/* the ROI's tiles ask for the rows of the tile this many on (2-8 gain alike, +4-5 %; all at once: the
   prefetches queue up and the tiles wait for the whole frame's worth) */
#define TILES_AHEAD 4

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
    float min_sigma;        /* narrower than this: a lone noisy pixel */
    int guard;              /* rows beyond the window that are still the stripe (no rival there) */
    int side_cols;          /* side stripes (peaks.PeakParams.side_support_cols; 0 off): neighbours searched */
    float side_px;          /* ... a neighbour's centre this near the side stripe's continues it */
    float side_gap;         /* ... a side stripe at least this many rows from the column's own */
} sl_params;

/* the side stripes of peaks.py's side_supported: a column's side stripe (side[c]; NaN none) replaces its own
   where a column within side_cols has its own stripe within side_px of it (the neighbours' own stripes are the
   evidence, so the columns' order is moot: the decisions first, then the replacements) */
static void side_pass(int w, const sl_params *q, float *pos, float *quality, float *side, const float *sideq) {
    int n = q->side_cols;
    float tol = q->side_px;
    for (int c = 0; c < w; c++) {
        float s = side[c];
        if (s != s) continue;
        int ok = 0;
        for (int d = 1; d <= n && !ok; d++) {
            if (c - d >= 0 && fabsf(pos[c - d] - s) <= tol) ok = 1;   /* (NaN: no stripe, never within) */
            if (c + d < w && fabsf(pos[c + d] - s) <= tol) ok = 1;
        }
        if (!ok) side[c] = NAN;
    }
    for (int c = 0; c < w; c++)
        if (side[c] == side[c]) { pos[c] = side[c]; quality[c] = sideq[c]; }
}

/* a lone pixel or a log-parabola sigma under min_sigma (background-free samples, as peaks.py) */
static inline int too_narrow(float sa, float sc, float denom, float min_sigma) {
    int lone = sa <= 0.f && sc <= 0.f;
    int narrow = sa > 0.f && sc > 0.f && denom < 0.f && -1.f / denom < min_sigma * min_sigma;
    return lone || narrow;
}

/* Fit the window round row p of column c; returns 1 if the stripe is clean (contrast, width). */
#define DEFINE_FIT(NAME, T)                                                                           \
static int NAME(const T *img, int h, int stride, int c, int p, const sl_params *q,                    \
                float *pos, float *contrast_out, float *background_out) {                             \
    int k = q->k;                                                                                       \
    float win[64] = {0};  /* (zeroed: gcc cannot see k >= 1 and warns) */                                \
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
    return contrast >= q->min_level && width2 <= q->max_sigma * q->max_sigma &&                         \
           !too_narrow(sa, sc, denom, q->min_sigma);                                                     \
}

/* One gathered window row (row offset o from the peak) into each column's sums: a function of its own so that
   the restrict qualifiers hold and gcc vectorises it (inside the caller's loop nest it does not: "complicated
   access pattern"); the per-column arithmetic and its order are unchanged, so the results are too. */
static inline void accumulate_row(const float *__restrict wj, float o, int n, const float *__restrict bgv,
                                  float *__restrict tot, float *__restrict mo1, float *__restrict mo2,
                                  float *__restrict top) {
    for (int i = 0; i < n; i++) {
        float v = wj[i], sg = v - bgv[i];
        sg = sg > 0.f ? sg : 0.f;
        tot[i] += sg; mo1[i] += sg * o; mo2[i] += sg * o * o;
        top[i] = v > top[i] ? v : top[i];
    }
}

/* The fit's rules per column from its sums and its window's three middle rows (wa, wb, wc: rows k-1, k, k+1),
   its brightest value (top) and its rival's (rv): background-free log-parabola, widths, contrast, quality; in
   bgv the offset to add to the peak row (NaN: no clean stripe), mo1 the quality, tot 1 for a double stripe,
   mo2 the contrast (tot 2: one stripe and a rival over the acceptance level, with side stripes on). Returns
   whether any column holds a double stripe or such a rival. Written for gcc to vectorise it (8-16
   columns an instruction, the log table read with gathers): a function of its own (restrict parameters),
   every quotient computed and then selected, the rules' conditions as chains of selects (gcc 12 gives up on
   && and on AND-ed comparisons of mixed masks here); the same arithmetic on the same values, so the same result. */
__attribute__((noinline))
static int fit_columns(int n, const float *__restrict wa, const float *__restrict wb, const float *__restrict wc,
                       const float *__restrict rv, const float *__restrict top, const sl_params *q,
                       float *__restrict bgv, float *__restrict tot, float *__restrict mo1, float *__restrict mo2) {
    float gmax2 = q->gauss_max_sigma * q->gauss_max_sigma, smax2 = q->max_sigma * q->max_sigma;
    float min_level = q->min_level, saturation = q->saturation, reflection = q->reflection_ratio;
    float min_sigma2 = q->min_sigma * q->min_sigma;
    float side_on = q->side_cols > 0 && q->double_mode != 0 ? 1.f : 0.f;
    for (int i = 0; i < n; i++) {
        float bg = bgv[i], total = tot[i];
        float c0 = mo1[i] / total;
        float cog = total > 0.f ? c0 : 0.f;
        float s0 = mo2[i] / total - cog * cog;
        float sigma2 = total > 0.f ? s0 : 0.f;
        float sa = wa[i] - bg, sb = wb[i] - bg, sc = wc[i] - bg;
        /* log_signal and log_raw (window values are whole numbers, |s| < 65536; LOG_TABLE[1] = log 1 = 0) */
        int ia = (int)sa, ib = (int)sb, ic = (int)sc;
        ia = ia > 0 ? ia : 0; ib = ib > 0 ? ib : 0; ic = ic > 0 ? ic : 0;
        float la = LOG_TABLE[ia], lb = LOG_TABLE[ib], lc = LOG_TABLE[ic];
        float denom = la - 2.f * lb + lc;
        float g0 = 0.5f * (la - lc) / denom;
        float gauss = denom != 0.f ? g0 : 0.f;
        int ra = (int)wa[i], rb = (int)wb[i], rc = (int)wc[i];
        ra = ra > 1 ? ra : 1; rb = rb > 1 ? rb : 1; rc = rc > 1 ? rc : 1;
        float raw_denom = LOG_TABLE[ra] - 2.f * LOG_TABLE[rb] + LOG_TABLE[rc];
        float w0 = -1.f / raw_denom;
        float width2 = raw_denom < 0.f ? w0 : sigma2;
        /* the log-parabola where its three samples carry it, else the CoG */
        float offset = gauss;
        offset = denom < 0.f ? offset : cog;
        offset = fabsf(gauss) <= 1.f ? offset : cog;
        offset = wb[i] < saturation ? offset : cog;
        offset = sa > 0.f ? offset : cog;
        offset = sc > 0.f ? offset : cog;
        offset = sigma2 <= gmax2 ? offset : cog;
        float contrast = top[i] - bg;
        /* clean: signal, contrast, not too wide, not too narrow (too_narrow(): a lone pixel, a narrow parabola) */
        float ok = total > 0.f ? 1.f : 0.f;
        ok = contrast >= min_level ? ok : 0.f;
        ok = width2 <= smax2 ? ok : 0.f;
        ok = sa > 0.f ? ok : (sc > 0.f ? ok : 0.f);
        float n0 = -1.f / denom, narrow = n0 < min_sigma2 ? 0.f : ok;
        narrow = denom < 0.f ? narrow : ok;
        narrow = sc > 0.f ? narrow : ok;
        ok = sa > 0.f ? narrow : ok;
        float r0 = (rv[i] - bg) / contrast;
        float ratio = contrast > 0.f ? r0 : 1.f;
        ratio = ratio < 0.f ? 0.f : ratio;
        float strength = contrast / (4.f * min_level);
        strength = strength > 1.f ? 1.f : strength;
        float single = ratio <= reflection ? ok : 0.f;   /* 1: one clean stripe */
        float quality = (1.f - ratio) * strength;
        /* with side stripes on: one clean stripe and a rival over the acceptance level (a side stripe maybe) */
        float dim = rv[i] - bg >= min_level ? single : 0.f;
        dim = side_on != 0.f ? dim : 0.f;
        bgv[i] = ok != 0.f ? offset : NAN;  /* the offset, NaN where not clean */
        mo1[i] = single != 0.f ? quality : 0.f;
        tot[i] = ok - single + 2.f * dim;   /* 1: a double stripe (clean, a rival too bright); 2: a dimmer rival */
        mo2[i] = contrast;
    }
    for (int i = 0; i < n; i++)
        if (tot[i] != 0.f) return 1;
    return 0;
}

/* The window fit of pass 4 on windows already gathered into rows (win: n_win rows of w floats, column i of
   row j = row pos - k + j of the i-th column fitted): background, CoG, log-parabola, widths, quality. One
   home for the rule, used by the full search (every column) and the ROI (the listed ones). Leaves per
   column i: bgv = the offset to add to its peak row (NaN: no clean stripe), mo1 = quality, tot = 1 for a
   double stripe (the caller's second pass), mo2 = its contrast; `doubles` says whether there is any. RIVAL_AT:
   the brightest rival's value for column i (an expression in i). */
#define FIT_GATHERED(N, RIVAL_AT)                                                                             \
    for (int i = 0; i < (N); i++) {                                                                           \
        float a = win[i], b = win[(size_t)(n_win - 1) * w + i];                                               \
        bgv[i] = a < b ? a : b; tot[i] = 0.f; mo1[i] = 0.f; mo2[i] = 0.f; top[i] = 0.f;                       \
    }                                                                                                         \
    for (int j = 0; j < n_win; j++)                                                                           \
        accumulate_row(win + (size_t)j * w, (float)(j - k), (N), bgv, tot, mo1, mo2, top);                   \
    float *__restrict rv = top + w;   /* the rivals' values, in the fits' order */                             \
    for (int i = 0; i < (N); i++) rv[i] = (float)(RIVAL_AT);                                                  \
    int doubles = fit_columns((N), win + (size_t)(k - 1) * w, win + (size_t)k * w, win + (size_t)(k + 1) * w,  \
                              rv, top, q, bgv, tot, mo1, mo2);

#define DEFINE_PEAKS(NAME, FIT, T)                                                                    \
int NAME(const T *__restrict img, int h, int w, int stride, const sl_params *q, float *__restrict pos,  \
         float *__restrict quality, uint16_t *__restrict colmax, uint16_t *__restrict best,              \
         uint16_t *__restrict lo, uint16_t *__restrict hi, uint16_t *__restrict blocks,                  \
         uint16_t *__restrict rival, uint16_t *__restrict rival_block, float *__restrict fwork) {        \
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
        if (b + PF_BLOCKS < nb) {  /* the block PF_BLOCKS on: asked of the memory before it is needed */     \
            const char *ahead = (const char *)(img + (size_t)(r + PF_BLOCKS * BLOCK) * stride);          \
            size_t bytes = (size_t)BLOCK * stride * sizeof(T);                                          \
            if (r + (PF_BLOCKS + 1) * BLOCK > h) bytes = (size_t)(h - r - PF_BLOCKS * BLOCK) * stride * sizeof(T); \
            for (size_t o = 0; o < bytes; o += 64) __builtin_prefetch(ahead + o);                      \
        }                                                                                               \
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
    /* the peak row: middle of the first maximum (in that block) and the end of the unbroken run of    \
       equal rows from it, at most 2k on (a saturated run across blocks), and the window's blocks */  \
    for (int c = 0; c < w; c++) {                                                                       \
        int r0 = best[c] * BLOCK, f = -1, l = -1;                                                       \
        for (int r = r0; r < r0 + BLOCK && r < h; r++) {                                                \
            if (img[(size_t)r * stride + c] == colmax[c]) { f = r; break; }                             \
        }                                                                                               \
        for (int r = f; f >= 0 && r <= f + 2 * k && r < h; r++) {                                      \
            if (img[(size_t)r * stride + c] != colmax[c]) break;                                        \
            l = r;                                                                                      \
        }                                                                                               \
        int p = f < 0 ? r0 : (f + l) / 2;                                                               \
        if (p < k) p = k;                                                                               \
        if (p > h - 1 - k) p = h - 1 - k;                                                               \
        int g0 = p - k - q->guard;                                                                      \
        lo[c] = (uint16_t)((g0 > 0 ? g0 : 0) / BLOCK);                                                  \
        hi[c] = (uint16_t)((p + k + q->guard) / BLOCK);                                                 \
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
    /* pass 4: fit every column's window, column-parallel (structure of arrays, so it vectorises):  \
       gather the window rows, then background, CoG, log-parabola, widths and quality per column */  \
    int n_win = 2 * k + 1;                                                                              \
    float *__restrict win = fwork, *__restrict bgv = fwork + (size_t)n_win * w;                         \
    float *__restrict tot = bgv + w, *__restrict mo1 = tot + w, *__restrict mo2 = mo1 + w;              \
    float *__restrict top = mo2 + w;                                                                    \
    for (int j = 0; j < n_win; j++) {                                                                   \
        float *__restrict wj = win + (size_t)j * w;                                                     \
        for (int c = 0; c < w; c++) wj[c] = (float)img[(size_t)((int)pos[c] - k + j) * stride + c];     \
    }                                                                                                   \
    FIT_GATHERED(w, rival[i]);                                                                          \
    for (int c = 0; c < w; c++) {                                                                       \
        pos[c] += bgv[c];                                                                               \
        quality[c] = mo1[c];                                                                            \
    }                                                                                                   \
    /* double stripes (few columns): reject, or fit the rival too and keep the requested side; with side     \
       stripes on, a dimmer rival too (the side stripe, side_pass) */                                     \
    float *__restrict side = fwork + (size_t)(n_win + 6) * w, *__restrict sideq = side + w;             \
    int side_on = q->side_cols > 0 && q->double_mode != 0;                                              \
    for (int c = 0; side_on && c < w; c++) side[c] = NAN;                                               \
    for (int c = 0; doubles && c < w; c++) {                                                            \
        if (tot[c] == 0.f) continue;                                                                    \
        if (q->double_mode == 0) { pos[c] = NAN; quality[c] = 0.f; continue; }                          \
        float centre = pos[c], contrast = mo2[c];                                                       \
        int b0 = rival_block[c] * BLOCK, peak_row = b0;                                                 \
        T bv = 0;                                                                                       \
        for (int r = b0; r < b0 + BLOCK && r < h; r++) {                                                \
            T v = img[(size_t)r * stride + c];                                                          \
            if (v > bv) { bv = v; peak_row = r; }                                                       \
        }                                                                                               \
        float other, ocontrast, obg;                                                                    \
        int oclean = FIT(img, h, stride, c, peak_row, q, &other, &ocontrast, &obg);                     \
        int take = oclean && (q->double_mode == 1 ? other < centre : other > centre);                  \
        float kept = take ? ocontrast : contrast;                                                       \
        float s2 = kept / (4.f * q->min_level);                                                         \
        if (tot[c] == 2.f) {   /* a side stripe: kept aside for side_pass */                            \
            float so = ocontrast / (4.f * q->min_level);                                                \
            if (take && fabsf(other - centre) >= q->side_gap) { side[c] = other; sideq[c] = 0.5f * (so > 1.f ? 1.f : so); } \
            continue;                                                                                   \
        }                                                                                               \
        pos[c] = take ? other : centre;                                                                 \
        quality[c] = 0.5f * (s2 > 1.f ? 1.f : s2);                                                      \
    }                                                                                                   \
    if (side_on) side_pass(w, q, pos, quality, side, sideq);                                            \
    return 0;                                                                                           \
}

DEFINE_FIT(fit_u8, uint8_t)
DEFINE_FIT(fit_u16, uint16_t)
DEFINE_PEAKS(sl_peaks_u8, fit_u8, uint8_t)
DEFINE_PEAKS(sl_peaks_u16, fit_u16, uint16_t)

/* ---- region of interest: per-column row windows that follow the stripe (roi.py) ----------------------
 *
 * sl_window_* searches column c only in its blocks first[c]..last[c] (inclusive, 4-row grid; first > last:
 * not searched), with the full search's rules: the first block holding the window's maximum and the middle
 * of the equal rows in it, the rival = the brightest in-window block outside the stripe's (guarded) blocks,
 * the same window fit on the image's own rows. So where a column's stripe and every rival lie in its window
 * its result is the full search's. Columns are taken TILE at a time (the union of their windows, row by row:
 * contiguous loads, vectorised), the fits only for the listed columns `cols` (all, or the few re-searched).
 */
#define TILE 32
#define GROUP 8   /* columns whose previous windows are pooled (see DEFINE_ROI) */
#define GROW_WAVES 64   /* at most: each wave reaches GROUP columns further */
#define INACTIVE 0xFFFF
typedef uint16_t vu16 __attribute__((vector_size(2 * TILE)));   /* a tile's columns, 16-bit lanes */
typedef uint8_t vu8 __attribute__((vector_size(TILE)));

#define NOISE_PAIRS 4

typedef struct {
    int margin;        /* a window is the previous centre +- margin rows, widened to whole blocks */
    int edge;          /* a peak this near its window's end (not the frame's) is searched again in full */
    int refresh;       /* window frames between full searches of the whole frame */
    int max_research;  /* more columns to search again than this: the whole frame instead */
    int noise_rows[NOISE_PAIRS];  /* peaks.frame_noise's rows: each frame's acceptance level measured here */
    double snr, floor, scale;     /* level = max(floor, snr x noise), noise in the frame's grey units */
} sl_roi;

/* the k-th smallest of a[0..n), values 0..65535: by counts of the high byte, then of the low byte in its bucket
   (two passes; four interleaved tallies, as the few distinct values would chain every increment on one) */
static int32_t select_kth(const int32_t *a, int n, int k) {
    uint32_t count[4][256];
    memset(count, 0, sizeof count);
    for (int i = 0; i < n; i++) count[i & 3][a[i] >> 8]++;
    int high = 0;
    for (;; high++) {
        uint32_t c = count[0][high] + count[1][high] + count[2][high] + count[3][high];
        if (high == 255 || (uint32_t)k < c) break;
        k -= (int)c;
    }
    memset(count, 0, sizeof count);
    for (int i = 0; i < n; i++) count[i & 3][a[i] & 255] += (a[i] >> 8) == high;
    int low = 0;
    for (;; low++) {
        uint32_t c = count[0][low] + count[1][low] + count[2][low] + count[3][low];
        if (low == 255 || (uint32_t)k < c) break;
        k -= (int)c;
    }
    return (int32_t)(high << 8 | low);
}

/* counts of |b[c] - a[c]| (8-bit rows, w columns) added to count[256]. A camera's noise makes most differences
   small, so values under SMALL_DIFF are counted 32 columns at a time (a byte counter per value and lane, emptied
   before it can wrap), the rare larger ones one by one: the same counts as a plain tally, several times faster
   (a tally's increments of the few common values wait on one another). */
#define SMALL_DIFF 16
typedef uint8_t vb32 __attribute__((vector_size(32)));
static void count_abs_diff_u8(const uint8_t *a, const uint8_t *b, int w, uint32_t *count) {
    vb32 acc[SMALL_DIFF];
    memset(acc, 0, sizeof acc);
    int c = 0, chunks = 0;
    for (; c + 32 <= w; c += 32) {
        vb32 x, y;
        memcpy(&x, a + c, sizeof x); memcpy(&y, b + c, sizeof y);
        vb32 gt = (vb32)(x > y), d = (gt & (x - y)) | (~gt & (y - x));
        for (int v = 0; v < SMALL_DIFF; v++) acc[v] -= (vb32)(d == (uint8_t)v);
        vb32 big = (vb32)(d >= (uint8_t)SMALL_DIFF);
        uint64_t any[4];
        memcpy(any, &big, sizeof any);
        if (any[0] | any[1] | any[2] | any[3]) {
            uint8_t lanes[32];
            memcpy(lanes, &d, sizeof lanes);
            for (int j = 0; j < 32; j++) if (lanes[j] >= SMALL_DIFF) count[lanes[j]]++;
        }
        if (++chunks == 255 || c + 64 > w) {   /* before a byte counter can wrap, and at the end */
            for (int v = 0; v < SMALL_DIFF; v++) {
                uint8_t lanes[32];
                memcpy(lanes, &acc[v], sizeof lanes);
                for (int j = 0; j < 32; j++) count[v] += lanes[j];
            }
            memset(acc, 0, sizeof acc);
            chunks = 0;
        }
    }
    for (; c < w; c++) { int d = (int)b[c] - (int)a[c]; count[d < 0 ? -d : d]++; }
}

/* peaks.py's frame_noise and PeakExtractor.levels for one frame, the same arithmetic (integers exact in
   double): the robust RMS of neighbouring rows' differences, over sqrt 2; the least accepted contrast */
#define DEFINE_LEVEL(NAME, T)                                                                         \
static float NAME(const T *img, int w, int stride, const sl_roi *roi, int32_t *work) {                \
    if (sizeof(T) == 1) {  /* 8-bit: differences 0..255, so one pass into counts gives median and sums */ \
        uint32_t count[256];                                                                           \
        memset(count, 0, sizeof count);                                                                \
        for (int p = 0; p < NOISE_PAIRS; p++) {                                                        \
            const uint8_t *a = (const uint8_t *)(img + (size_t)roi->noise_rows[p] * stride);           \
            count_abs_diff_u8(a, a + stride * sizeof(T), w, count);                                    \
        }                                                                                              \
        int m = NOISE_PAIRS * w, k = m / 2, v = 0;                                                     \
        for (;; v++) {                                                                                 \
            int n = (int)count[v];                                                                     \
            if (v == 255 || k < n) break;                                                              \
            k -= n;                                                                                    \
        }                                                                                              \
        double cut = 5.0 * 1.4826 * (double)v;                                                         \
        if (cut < 3.0 * roi->scale) cut = 3.0 * roi->scale;                                            \
        int64_t sum = 0, inside = 0;                                                                   \
        for (int u = 0; u < 256 && (double)u <= cut; u++) {                                           \
            int64_t n = (int64_t)count[u];                                                             \
            sum += n * u * u; inside += n;                                                             \
        }                                                                                              \
        double noise = sqrt(0.5 * ((double)sum / (double)(inside > 1 ? inside : 1)));                  \
        double level = roi->snr * noise;                                                               \
        return (float)(level > roi->floor ? level : roi->floor);                                       \
    }                                                                                                  \
    int m = 0;                                                                                         \
    for (int p = 0; p < NOISE_PAIRS; p++) {                                                            \
        const T *a = img + (size_t)roi->noise_rows[p] * stride, *b = a + stride;                       \
        for (int c = 0; c < w; c++) { int32_t d = (int32_t)b[c] - (int32_t)a[c]; work[m++] = d < 0 ? -d : d; } \
    }                                                                                                  \
    double median = (double)select_kth(work, m, m / 2);                                                \
    double cut = 5.0 * 1.4826 * median;                                                                \
    if (cut < 3.0 * roi->scale) cut = 3.0 * roi->scale;                                                \
    int64_t sum = 0, count = 0;                                                                        \
    for (int i = 0; i < m; i++)                                                                        \
        if ((double)work[i] <= cut) { sum += (int64_t)work[i] * work[i]; count++; }                    \
    double noise = sqrt(0.5 * ((double)sum / (double)(count > 1 ? count : 1)));                        \
    double level = roi->snr * noise;                                                                   \
    return (float)(level > roi->floor ? level : roi->floor);                                           \
}

DEFINE_LEVEL(level_u8, uint8_t)
DEFINE_LEVEL(level_u16, uint16_t)

/* n frames of one stack in one call (frame_stride elements apart): pos and quality are (n, w); levels[i]
   is frame i's least accepted contrast (peaks.py: snr x the frame's noise, floored), or levels NULL: measured
   here on each frame (as the ROI does, from `noise`'s rows, snr, floor and scale: peaks.frame_noise's
   arithmetic; in numpy it cost a third of the full search at 752x480) */
#define DEFINE_BATCH(NAME, ONE, LEVEL, T)                                                             \
int NAME(const T *img, int n, int h, int w, int stride, long frame_stride, const sl_params *q,        \
         const float *levels, const sl_roi *noise, float *pos, float *quality, uint16_t *colmax,       \
         uint16_t *best, uint16_t *lo, uint16_t *hi, uint16_t *blocks, uint16_t *rival,                \
         uint16_t *rival_block, float *fwork) {                                                       \
    if (!levels) {                                                                                    \
        if (!noise) return -2;                                                                        \
        for (int j = 0; j < NOISE_PAIRS; j++)                                                         \
            if (noise->noise_rows[j] < 0 || noise->noise_rows[j] > h - 2) return -2;                  \
    }                                                                                                 \
    sl_params frame_q = *q;                                                                           \
    for (int i = 0; i < n; i++) {                                                                     \
        const T *f = img + (size_t)i * frame_stride;                                                  \
        frame_q.min_level = levels ? levels[i] : LEVEL(f, w, stride, noise, (int32_t *)fwork);        \
        int status = ONE(f, h, w, stride, &frame_q, pos + (size_t)i * w,                              \
                         quality + (size_t)i * w, colmax, best, lo, hi, blocks, rival, rival_block,   \
                         fwork);                                                                      \
        if (status != 0) return status;                                                               \
    }                                                                                                 \
    return 0;                                                                                         \
}

DEFINE_BATCH(sl_peaks_batch_u8, sl_peaks_u8, level_u8, uint8_t)
DEFINE_BATCH(sl_peaks_batch_u16, sl_peaks_u16, level_u16, uint16_t)

/* stats (int64): 0 frames, 1 full searches, 2 of them periodic, 3 of them for too many lost columns,
   4 columns searched again in full, 5 column-rows read (sum over columns), 6 frames since the last full
   search (state, in/out), 7 whether prev holds a frame (state), 8 columns searched again in a widened window
   (beside a stripe that moved) */
#define DEFINE_WINDOW(NAME, FIT, T, VT)                                                                 \
static void NAME(const T *__restrict img, int h, int w, int stride, const sl_params *q,               \
                 const uint16_t *__restrict first, const uint16_t *__restrict last,                    \
                 const uint16_t *__restrict cols, int ncols, float *__restrict pos, float *__restrict quality, \
                 uint16_t *__restrict rival, uint16_t *__restrict rival_row, uint16_t *__restrict tiles, \
                 uint16_t *__restrict blockmax, float *__restrict fwork, uint16_t *__restrict slot,     \
                 int64_t *__restrict touched) {                                                        \
    int k = q->k, nb = (h + BLOCK - 1) / BLOCK;                                                        \
    /* the fits' rows (win: row j of the i-th listed column's window at j * w + i), gathered tile by tile \
       right after its pass, while its rows are in the cache (slot: a column's i; INACTIVE: not listed).   \
       Every caller lists exactly the columns it gives a window (first <= last), so each is gathered. */   \
    int n_win = 2 * k + 1;                                                                             \
    float *__restrict win = fwork, *__restrict bgv = fwork + (size_t)n_win * w;                        \
    float *__restrict tot = bgv + w, *__restrict mo1 = tot + w, *__restrict mo2 = mo1 + w;             \
    float *__restrict top = mo2 + w;                                                                   \
    for (int c = 0; c < w; c++) slot[c] = INACTIVE;                                                    \
    for (int i = 0; i < ncols; i++) slot[cols[i]] = (uint16_t)i;                                       \
    /* tiles of TILE columns as one vector each (GCC vector extensions: the compiler's own SIMD width); \
       the last tile ends at the frame's edge, overlapping the one before (a column's result depends on  \
       its own window only) */                                                                         \
    /* each tile's rows first, asked of the memory TILES_AHEAD tiles before they are searched: a window is \
       a few short pieces of many rows, which the hardware's prefetchers do not foresee (each its own miss) */ \
    for (int t0 = 0, t = 0; t0 < w; t0 += TILE, t++) {                                                 \
        int c0 = t0 + TILE <= w ? t0 : w - TILE, b0 = nb, b1 = -1;                                     \
        for (int c = c0; c < c0 + TILE; c++) {                                                         \
            if (first[c] > last[c]) continue;                                                          \
            if (first[c] < b0) b0 = first[c];                                                          \
            if (last[c] > b1) b1 = last[c];                                                            \
        }                                                                                              \
        int r0 = b1 < b0 ? 0 : b0 * BLOCK, r1 = b1 < b0 ? 0 : (b1 + 1) * BLOCK < h ? (b1 + 1) * BLOCK : h; \
        tiles[2 * t] = (uint16_t)r0; tiles[2 * t + 1] = (uint16_t)r1;                                  \
        for (int r = r0; t < TILES_AHEAD && r < r1; r++) __builtin_prefetch(img + (size_t)r * stride + c0); \
    }                                                                                                  \
    int n_tiles = (w + TILE - 1) / TILE;                                                               \
    for (int t0 = 0, t = 0; t0 < w; t0 += TILE, t++) {                                                 \
        int c0 = t0 + TILE <= w ? t0 : w - TILE, r0 = tiles[2 * t], r1 = tiles[2 * t + 1];            \
        if (t + TILES_AHEAD < n_tiles) {                                                               \
            int ta = t + TILES_AHEAD, ca = ta * TILE + TILE <= w ? ta * TILE : w - TILE;               \
            for (int r = tiles[2 * ta]; r < tiles[2 * ta + 1]; r++) __builtin_prefetch(img + (size_t)r * stride + ca); \
        }                                                                                              \
        if (r1 <= r0) continue;                                                                        \
        int b0 = r0 / BLOCK;                                                                           \
        *touched += (int64_t)(r1 - r0) * (c0 + TILE - t0);                                             \
        vu16 fi, la, x;                                                                                \
        memcpy(&fi, first + c0, sizeof fi); memcpy(&la, last + c0, sizeof la);                         \
        vu16 fr, lr, zero = fi ^ fi;                                                                   \
        /* each block's maximum (0 outside a column's window: for the rival too), block by block: a block's \
           in-window lanes are one mask, and a block in no column's window (between two columns' windows)   \
           holds nothing: its rows are not read (v would be 0 in every lane) */                              \
        for (int b = b0; b * BLOCK < r1; b++) {                                                        \
            uint16_t bb = (uint16_t)b;                                                                 \
            vu16 in = (vu16)((fi <= bb) & (la >= bb)), bm = zero;                                      \
            uint16_t any[TILE]; memcpy(any, &in, sizeof any);                                          \
            int live = 0;                                                                              \
            for (int j = 0; j < TILE; j++) live |= any[j];                                             \
            int re = (b + 1) * BLOCK < r1 ? (b + 1) * BLOCK : r1;                                      \
            for (int r = b * BLOCK; live && r < re; r++) {                                             \
                { VT raw; memcpy(&raw, img + (size_t)r * stride + c0, sizeof raw); x = __builtin_convertvector(raw, vu16); } \
                vu16 v = x & in;                                                                       \
                vu16 up = (vu16)(v > bm);                                                              \
                bm = (up & v) | (~up & bm);                                                            \
            }                                                                                          \
            memcpy(blockmax + (size_t)(b - b0) * TILE, &bm, sizeof bm);                                \
        }                                                                                              \
        /* the window's maximum and the first block holding it (a dark window: its first block) */    \
        vu16 m = zero, fb = fi;                                                                        \
        for (int b = b0; b * BLOCK < r1; b++) {                                                        \
            memcpy(&x, blockmax + (size_t)(b - b0) * TILE, sizeof x);                                  \
            vu16 gt = (vu16)(x > m);                                                                   \
            fb = (gt & (uint16_t)b) | (~gt & fb);                                                      \
            m = (gt & x) | (~gt & m);                                                                  \
        }                                                                                              \
        /* in that block (its rows just read): the first row equal to the maximum, and the end of the      \
           unbroken run of equal rows from it, at most 2k on and inside the column's window */              \
        uint16_t fa[TILE], lb_[TILE], mx[TILE], fbl[TILE];                                             \
        memcpy(mx, &m, sizeof mx); memcpy(fbl, &fb, sizeof fbl);                                       \
        for (int j = 0; j < TILE; j++) {                                                               \
            int c = c0 + j;                                                                            \
            if (first[c] > last[c]) { fa[j] = lb_[j] = 0; continue; }                                  \
            int r = fbl[j] * BLOCK, end = r + BLOCK < h ? r + BLOCK : h, f = r;                        \
            for (; r < end; r++) if (img[(size_t)r * stride + c] == mx[j]) { f = r; break; }           \
            int l = f, lim = f + 2 * k;                                                                \
            if (lim > 65535) lim = f;   /* (as the 16-bit row arithmetic this replaced: no run) */    \
            for (r = f + 1; r <= lim && r < h && r / BLOCK <= last[c]; r++) {                          \
                if (img[(size_t)r * stride + c] != mx[j]) break;                                       \
                l = r;                                                                                 \
            }                                                                                          \
            fa[j] = (uint16_t)f; lb_[j] = (uint16_t)l;                                                 \
        }                                                                                              \
        /* the peak row, and the blocks round it that are the stripe itself (into fr / lr) */          \
        for (int j = 0; j < TILE; j++) {                                                               \
            int c = c0 + j, p = (fa[j] + lb_[j]) / 2;                                                  \
            if (p < k) p = k;                                                                          \
            if (p > h - 1 - k) p = h - 1 - k;                                                          \
            int g0 = p - k - q->guard;                                                                 \
            pos[c] = first[c] <= last[c] ? (float)p : pos[c];  /* others keep their result */          \
            fa[j] = (uint16_t)((g0 > 0 ? g0 : 0) / BLOCK);                                             \
            lb_[j] = (uint16_t)((p + k + q->guard) / BLOCK);                                           \
        }                                                                                              \
        memcpy(&fr, fa, sizeof fa); memcpy(&lr, lb_, sizeof lb_);                                      \
        for (int j = 0; j < TILE; j++) {                                                               \
            int c = c0 + j, i = slot[c];                                                               \
            if (i == INACTIVE || first[c] > last[c]) continue;                                         \
            const T *col = img + (size_t)((int)pos[c] - k) * stride + c;                               \
            for (int jj = 0; jj < n_win; jj++) win[(size_t)jj * w + i] = (float)col[(size_t)jj * stride]; \
        }                                                                                              \
        /* the rival: brightest in-window block outside those blocks (the first with it; rw: its row 0) */ \
        vu16 rv = fi ^ fi, rw = rv;                                                                    \
        for (int b = r0 / BLOCK; b * BLOCK < r1; b++) {                                                \
            uint16_t bb = (uint16_t)b, br = (uint16_t)(b * BLOCK);                                     \
            memcpy(&x, blockmax + (size_t)(b - b0) * TILE, sizeof x);                                  \
            vu16 v = x & (vu16)((fr > bb) | (lr < bb));                                                \
            vu16 better = (vu16)(v > rv);                                                              \
            rw = (better & br) | (~better & rw);                                                       \
            rv = (better & v) | (~better & rv);                                                        \
        }                                                                                              \
        memcpy(rival + c0, &rv, sizeof rv); memcpy(rival_row + c0, &rw, sizeof rw);                    \
    }                                                                                                  \
    /* the fits of the listed columns, column-parallel (as the full search's pass 4) */               \
    FIT_GATHERED(ncols, rival[cols[i]]);                                                               \
    for (int i = 0; i < ncols; i++) {                                                                  \
        int c = cols[i];                                                                               \
        pos[c] += bgv[i];                                                                              \
        quality[c] = mo1[i];                                                                           \
    }                                                                                                  \
    /* double stripes (few columns): reject, or fit the rival too and keep the requested side; with side     \
       stripes on, a dimmer rival too (each listed column's side stripe anew: side_pass runs on the frame) */ \
    float *__restrict side = fwork + (size_t)(n_win + 6) * w, *__restrict sideq = side + w;            \
    int side_on = q->side_cols > 0 && q->double_mode != 0;                                             \
    for (int i = 0; side_on && i < ncols; i++) side[cols[i]] = NAN;                                    \
    for (int i = 0; doubles && i < ncols; i++) {                                                       \
        if (tot[i] == 0.f) continue;                                                                   \
        int c = cols[i];                                                                               \
        if (q->double_mode == 0) { pos[c] = NAN; continue; }                                           \
        float centre = pos[c], contrast = mo2[i];                                                      \
        int b0 = (rival_row[c] / BLOCK) * BLOCK, peak_row = b0;                                        \
        T bv = 0;                                                                                      \
        for (int r = b0; r < b0 + BLOCK && r < h; r++) {                                               \
            T v = img[(size_t)r * stride + c];                                                         \
            if (v > bv) { bv = v; peak_row = r; }                                                      \
        }                                                                                              \
        float other, ocontrast, obg;                                                                   \
        int oclean = FIT(img, h, stride, c, peak_row, q, &other, &ocontrast, &obg);                    \
        int take = oclean && (q->double_mode == 1 ? other < centre : other > centre);                 \
        float kept = take ? ocontrast : contrast;                                                      \
        float s2 = kept / (4.f * q->min_level);                                                        \
        if (tot[i] == 2.f) {   /* a side stripe: kept aside for side_pass */                           \
            float so = ocontrast / (4.f * q->min_level);                                               \
            if (take && fabsf(other - centre) >= q->side_gap) { side[c] = other; sideq[c] = 0.5f * (so > 1.f ? 1.f : so); } \
            continue;                                                                                  \
        }                                                                                              \
        pos[c] = take ? other : centre;                                                                \
        quality[c] = 0.5f * (s2 > 1.f ? 1.f : s2);                                                     \
    }                                                                                                  \
}

/* A batch of frames in order, each searched in windows round the previous frame's stripe (prev: (w,) in/out,
   the newest frame's positions), columns whose stripe left its window searched again in full, the whole
   frame every `refresh` frames, when no column had a stripe, or when more than max_research columns left. */
#define DEFINE_ROI(NAME, ONE, WINDOW, LEVEL, T)                                                            \
int NAME(const T *img, int n, int h, int w, int stride, long frame_stride, const sl_params *q,        \
         const float *levels, const sl_roi *roi, float *prev, int64_t *stats, float *pos, float *quality, \
         uint16_t *colmax, uint16_t *best, uint16_t *lo, uint16_t *hi, uint16_t *blocks, uint16_t *rival, \
         uint16_t *rival_block, float *fwork, uint16_t *first, uint16_t *last, uint16_t *cols,      \
         uint16_t *slot) {       \
    int nb = (h + BLOCK - 1) / BLOCK, k = q->k;                                                       \
    if (k < 1 || 2 * k + 1 > 64 || h < 2 * k + 3 || h > 65535 - 2 * BLOCK || w < TILE) return -1;    \
    if (roi->margin < 1 || roi->refresh < 1) return -2;                                              \
    for (int j = 0; j < NOISE_PAIRS; j++)                                                              \
        if (roi->noise_rows[j] < 0 || roi->noise_rows[j] > h - 2) return -2;                           \
    init_log_table();                                                                                  \
    sl_params frame_q = *q;                                                                            \
    for (int i = 0; i < n; i++) {                                                                      \
        const T *f = img + (size_t)i * frame_stride;                                                   \
        float *P = pos + (size_t)i * w, *Q = quality + (size_t)i * w;                                  \
        frame_q.min_level = levels ? levels[i] : LEVEL(f, w, stride, roi, (int32_t *)fwork);          \
        stats[0] += 1;                                                                                 \
        int full = !stats[7] || stats[6] >= roi->refresh, any = 0;                                     \
        if (!full) {                                                                                   \
            /* each column's window round its previous centre (INACTIVE: it had no stripe) */          \
            for (int c = 0; c < w; c++) {                                                              \
                float v = prev[c];                                                                     \
                if (v == v) {                                                                          \
                    int centre = (int)(v + 0.5f);                                                      \
                    int a = centre - roi->margin, b = centre + roi->margin;                            \
                    a = a < 0 ? 0 : a; b = b > h - 1 ? h - 1 : b;                                      \
                    first[c] = (uint16_t)(a / BLOCK); last[c] = (uint16_t)(b / BLOCK); any = 1;        \
                } else { first[c] = INACTIVE; last[c] = 0; }                                           \
            }                                                                                          \
            full = !any;                                                                               \
        }                                                                                              \
        if (!full) {                                                                                   \
            /* the union of each group of GROUP columns' windows (INACTIVE: none had a stripe); a column's \
               window is the union of its group's and the two beside it, so a stripe that appears next to   \
               where a neighbour's was (a part's chord widening frame by frame) is in it, and so is any     \
               rival there. A group without any stripe is searched in full (a stripe may appear anywhere in \
               a shadow that ends, and no window would see it) */                                           \
            int ng = (w + GROUP - 1) / GROUP;                                                              \
            for (int g = 0; g < ng; g++) {                                                                 \
                int a = INACTIVE, b = 0;                                                                   \
                for (int c = g * GROUP; c < w && c < (g + 1) * GROUP; c++) {                               \
                    if (first[c] == INACTIVE) continue;                                                    \
                    if (first[c] < a) a = first[c];                                                        \
                    if (last[c] > b) b = last[c];                                                          \
                }                                                                                          \
                lo[g] = (uint16_t)a; hi[g] = (uint16_t)b;                                                  \
            }                                                                                              \
            for (int c = 0; c < w; c++) {                                                                  \
                int g = c / GROUP, a = lo[g], b = hi[g];                                                   \
                if (a == INACTIVE) { first[c] = 0; last[c] = (uint16_t)(nb - 1); continue; }               \
                if (g > 0 && lo[g - 1] != INACTIVE) { if (lo[g - 1] < a) a = lo[g - 1]; if (hi[g - 1] > b) b = hi[g - 1]; } \
                if (g + 1 < ng && lo[g + 1] != INACTIVE) { if (lo[g + 1] < a) a = lo[g + 1]; if (hi[g + 1] > b) b = hi[g + 1]; } \
                first[c] = (uint16_t)a; last[c] = (uint16_t)b;                                             \
            }                                                                                              \
            for (int c = 0; c < w; c++) cols[c] = (uint16_t)c;                                         \
            WINDOW(f, h, w, stride, &frame_q, first, last, cols, w, P, Q, rival, rival_block, colmax,  \
                   blocks, fwork, slot,                                                                \
                   &stats[5]);                                                                         \
            /* columns to search again in full: a stripe lost from its window, a peak at its end */   \
            int nres = 0;                                                                              \
            for (int c = 0; c < w; c++) {                                                              \
                float p = P[c];                                                                        \
                int lost = prev[c] == prev[c] && p != p;                                               \
                int top = first[c] * BLOCK, bottom = (last[c] + 1) * BLOCK - 1;                        \
                int edge = p == p && ((top > 0 && p < (float)(top + roi->edge)) ||                     \
                                      (bottom < h - 1 && p > (float)(bottom - roi->edge)));            \
                if (lost || edge) cols[nres++] = (uint16_t)c;                                          \
            }                                                                                          \
            /* keep each column's window (lo, best) and flags (hi: 1 done, 2 moved in this wave) */     \
            for (int c = 0; c < w; c++) { lo[c] = first[c]; best[c] = last[c]; hi[c] = 0; }            \
            if (nres > roi->max_research) { full = 1; stats[3] += 1; }                                 \
            else if (nres) {                                                                           \
                for (int c = 0; c < w; c++) { first[c] = INACTIVE; last[c] = 0; }                      \
                for (int j = 0; j < nres; j++) { first[cols[j]] = 0; last[cols[j]] = (uint16_t)(nb - 1); hi[cols[j]] = 1; } \
                WINDOW(f, h, w, stride, &frame_q, first, last, cols, nres, P, Q, rival, rival_block,   \
                       colmax, blocks, fwork, slot, &stats[5]);                                              \
                stats[4] += nres;                                                                      \
            }                                                                                          \
            /* a stripe that moved (new in its column, or more than margin rows from the previous one) may \
               have moved in the neighbours too, outside their windows (a part's front entering, a stripe  \
               spreading along the profile as a shadow ends): the columns within GROUP of it are searched  \
               again in their window widened to take it in, wave after wave while stripes keep moving */   \
            int moved = 0;                                                                             \
            for (int c = 0; !full && c < w; c++) {                                                     \
                float p = P[c], v = prev[c];                                                           \
                if (p == p && (v != v || fabsf(p - v) > (float)roi->margin)) { hi[c] |= 2; moved = 1; } \
            }                                                                                          \
            for (int wave = 0; moved && !full && wave < GROW_WAVES; wave++) {                          \
                int n = 0;                                                                             \
                for (int c = 0; c < w; c++) { first[c] = INACTIVE; last[c] = 0; }                      \
                for (int c = 0; c < w; c++) {                                                          \
                    if (!(hi[c] & 2)) continue;                                                        \
                    int centre = (int)(P[c] + 0.5f);                                                   \
                    int a = centre - roi->margin, b = centre + roi->margin;                            \
                    a = (a < 0 ? 0 : a) / BLOCK; b = (b > h - 1 ? h - 1 : b) / BLOCK;                  \
                    for (int d = c - GROUP; d <= c + GROUP; d++) {                                     \
                        if (d < 0 || d >= w || hi[d]) continue;   /* done, or moved itself */          \
                        if (a >= lo[d] && b <= best[d]) continue; /* its window held it already */      \
                        if (first[d] == INACTIVE) {                                                    \
                            cols[n++] = (uint16_t)d; first[d] = lo[d]; last[d] = best[d];              \
                        }                                                                              \
                        if (a < first[d]) first[d] = (uint16_t)a;                                      \
                        if (b > last[d]) last[d] = (uint16_t)b;                                        \
                    }                                                                                  \
                }                                                                                      \
                for (int c = 0; c < w; c++) hi[c] &= 1;                                                \
                if (!n) break;                                                                         \
                WINDOW(f, h, w, stride, &frame_q, first, last, cols, n, P, Q, rival, rival_block,      \
                       colmax, blocks, fwork, slot, &stats[5]);                                              \
                stats[8] += n;                                                                         \
                for (int j = 0; j < n; j++) {                                                          \
                    int d = cols[j];                                                                   \
                    float p = P[d], v = prev[d];                                                       \
                    hi[d] = (uint16_t)(1 | ((p == p && (v != v || fabsf(p - v) > (float)roi->margin)) ? 2 : 0)); \
                }                                                                                      \
            }                                                                                          \
            /* side stripes last, on the frame's own stripes (as the full search's, peaks.side_supported) */ \
            if (!full && q->side_cols > 0 && q->double_mode != 0)                                      \
                side_pass(w, q, P, Q, fwork + (size_t)(2 * k + 1 + 6) * w, fwork + (size_t)(2 * k + 1 + 7) * w); \
            if (!full) stats[6] += 1;                                                                  \
        } else stats[2] += 1;                                                                          \
        if (full) {                                                                                    \
            int status = ONE(f, h, w, stride, &frame_q, P, Q, colmax, best, lo, hi, blocks, rival,     \
                             rival_block, fwork);                                                      \
            if (status != 0) return status;                                                            \
            stats[1] += 1; stats[5] += (int64_t)h * w; stats[6] = 0;                                   \
        }                                                                                              \
        memcpy(prev, P, sizeof(float) * (size_t)w);                                                    \
        stats[7] = 1;                                                                                  \
    }                                                                                                  \
    return 0;                                                                                          \
}

DEFINE_WINDOW(window_u8, fit_u8, uint8_t, vu8)
DEFINE_WINDOW(window_u16, fit_u16, uint16_t, vu16)
DEFINE_ROI(sl_peaks_roi_u8, sl_peaks_u8, window_u8, level_u8, uint8_t)
DEFINE_ROI(sl_peaks_roi_u16, sl_peaks_u16, window_u16, level_u16, uint16_t)
