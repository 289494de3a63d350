// The head's coarse windows over the quarter-resolution base: box means (box_mix) and guided
// filters (guided_mix), ops.aggregate's box_filter and guided_filter.

#include "vec.h"

namespace {

// coarse = sum_k g_k * box_{r_k}(quarter): means over (2 r_k + 1)^2 windows clipped to the image,
// along W then H (ops.aggregate.box_filter), in (B, h, w, D) memory. Per tile of kBoxTile columns
// (its horizontal means of every radius, all rows, stay in L2: ~0.9 MB at D = 96), two steps:
// the horizontal means of all radii together (the windows are nested, so each radius's sum
// extends the next smaller one's: 2 r_max additions per value in all), then per output row the
// vertical sums of each radius's 2 r_k + 1 rows, four 16-lane vectors at a time in registers.
constexpr int64_t kBoxTile = 8;  // pixels

inline void box_horizontal(const float* q, int64_t x, int64_t w, int64_t D, int64_t d0, int64_t lanes,
                           const int64_t* radii, const int64_t* order, int64_t n, float* const* dst) {
    v16f acc{};
    alignas(64) float lane_buf[16] = {};
    auto load_part = [&](const float* src) {
        if (lanes == kLanes) return load16(src);
        std::copy(src, src + lanes, lane_buf);
        return load16(lane_buf);
    };
    acc = load_part(q + x * D + d0);
    int64_t count = 1, next = 0;
    const int64_t r_max = radii[order[n - 1]];
    for (int64_t i = 1; i <= r_max; ++i) {
        if (x - i >= 0) acc += load_part(q + (x - i) * D + d0), ++count;
        if (x + i < w) acc += load_part(q + (x + i) * D + d0), ++count;
        for (; next < n && radii[order[next]] == i; ++next) {
            const v16f mean = acc * (1.0f / static_cast<float>(count));
            if (lanes == kLanes) store16(dst[order[next]] + d0, mean);
            else
                for (int64_t j = 0; j < lanes; ++j) dst[order[next]][d0 + j] = mean[j];
        }
    }
}

void box_mix(const float* quarter, int64_t B, int64_t h, int64_t w, int64_t D, const int64_t* radii,
             const float* gains, int64_t n, float* coarse) {
    std::vector<int64_t> order(n);  // radii ascending
    for (int64_t k = 0; k < n; ++k) order[k] = k;
    std::sort(order.begin(), order.end(), [&](int64_t a, int64_t b) { return radii[a] < radii[b]; });
    const int64_t tiles = (w + kBoxTile - 1) / kBoxTile, tile_row = kBoxTile * D;
#pragma omp parallel
    {
        std::vector<float> horizontal(n * h * tile_row);  // [k][y][x in tile][d]
        std::vector<float*> dst(n);
#pragma omp for collapse(2) schedule(static)
        for (int64_t b = 0; b < B; ++b) {
            for (int64_t t = 0; t < tiles; ++t) {
                const int64_t xa = t * kBoxTile, xb = std::min(xa + kBoxTile, w), values = (xb - xa) * D;
                for (int64_t y = 0; y < h; ++y) {
                    const float* q = quarter + (b * h + y) * w * D;
                    for (int64_t x = xa; x < xb; ++x) {
                        for (int64_t k = 0; k < n; ++k) dst[k] = horizontal.data() + (k * h + y) * tile_row + (x - xa) * D;
                        for (int64_t d0 = 0; d0 < D; d0 += kLanes)
                            box_horizontal(q, x, w, D, d0, std::min(kLanes, D - d0), radii, order.data(), n, dst.data());
                    }
                }
                for (int64_t y = 0; y < h; ++y) {
                    float* out = coarse + ((b * h + y) * w + xa) * D;
                    constexpr int64_t kStep = 4 * kRegLanes;
                    int64_t i = 0;
                    for (; i + kStep <= values; i += kStep) {
                        vreg total[4] = {};
                        for (int64_t k = 0; k < n; ++k) {
                            const int64_t y0 = std::max(y - radii[k], int64_t{0}), y1 = std::min(y + radii[k], h - 1);
                            const float* src = horizontal.data() + (k * h + y0) * tile_row + i;
                            vreg sum[4] = {};
                            for (int64_t j = y0; j <= y1; ++j, src += tile_row)
#pragma GCC unroll 4
                                for (int v = 0; v < 4; ++v) sum[v] += load_reg(src + v * kRegLanes);
                            const float scale = gains[k] / static_cast<float>(y1 - y0 + 1);
#pragma GCC unroll 4
                            for (int v = 0; v < 4; ++v) total[v] += sum[v] * scale;
                        }
#pragma GCC unroll 4
                        for (int v = 0; v < 4; ++v) store_reg(out + i + v * kRegLanes, total[v]);
                    }
                    for (; i < values; ++i) {  // the tail when a tile's values are not a multiple of kStep
                        float total = 0.0f;
                        for (int64_t k = 0; k < n; ++k) {
                            const int64_t y0 = std::max(y - radii[k], int64_t{0}), y1 = std::min(y + radii[k], h - 1);
                            float sum = 0.0f;
                            for (int64_t j = y0; j <= y1; ++j) sum += horizontal[(k * h + j) * tile_row + i];
                            total += sum * (gains[k] / static_cast<float>(y1 - y0 + 1));
                        }
                        out[i] = total;
                    }
                }
            }
        }
    }
}

// guided_mix: coarse = the gains' sum over radii of He et al.'s guided filter of every disparity
// slice of quarter (B, h, w, D channels-last) with the grey guide (B, h, w), windows clipped to
// the image (ops.aggregate.guided_filter with box_filter's means, the same arithmetic):
//   a = (mean(I p) - mean(I) mean(p)) / (var(I) + eps), b = mean(p) - a mean(I),
//   q = mean(a) I + mean(b).
// Two passes per radius, each a separable window sum in a thread's buffers (sliding, restarted
// every kGuidedRows rows and pixels): the first writes a and b, the second their means into q.
// Replaces 4 box means of the volume and about ten element-wise passes per radius.

// Window means of the guide and of its square over (2r + 1)^2, clipped: one channel, in double.
void guide_moments(const float* guide, int64_t h, int64_t w, int64_t r, float* mean, float* var) {
    std::vector<double> s(h * w), s2(h * w);
#pragma omp parallel for schedule(static)
    for (int64_t y = 0; y < h; ++y)
        for (int64_t x = 0; x < w; ++x) {
            double a = 0, a2 = 0;
            for (int64_t i = std::max(x - r, int64_t{0}); i <= std::min(x + r, w - 1); ++i) {
                const double v = guide[y * w + i];
                a += v, a2 += v * v;
            }
            s[y * w + x] = a, s2[y * w + x] = a2;
        }
#pragma omp parallel for schedule(static)
    for (int64_t y = 0; y < h; ++y) {
        const int64_t y0 = std::max(y - r, int64_t{0}), y1 = std::min(y + r, h - 1);
        for (int64_t x = 0; x < w; ++x) {
            const int64_t count = (y1 - y0 + 1) * (std::min(x + r, w - 1) - std::max(x - r, int64_t{0}) + 1);
            double a = 0, a2 = 0;
            for (int64_t j = y0; j <= y1; ++j) a += s[j * w + x], a2 += s2[j * w + x];
            const float m = static_cast<float>(a / count), m2 = static_cast<float>(a2 / count);
            mean[y * w + x] = m, var[y * w + x] = m2 - m * m;
        }
    }
}

// Each pass works on chunks of kGuidedChunk pixels of a row: the vertical window sums of the
// chunk's columns and its r columns either side, then each pixel's horizontal window of them.
// A whole row's sums (and their means) would not stay in L2 beside the rows being read.
constexpr int64_t kGuidedChunk = 64;  // pixels
// Per block of kGuidedRows rows of a chunk, its first row's vertical sums are summed directly and
// each next row's slid from them (+ the row entering, - the row leaving): 2 rows read where a
// direct sum reads 2 r + 1, and the float error of the sliding stays a few rows long (running
// sums over whole rows drift far from float64 means: docs/speed.md). Pixels along a chunk alike.
constexpr int64_t kGuidedRows = 8;

// Vertical sums over rows [y0, y1] of columns [ca, cb) of planes of w x D rows, into sa and sb
// ((cb - ca) x D): of src_a and src_b, or with `weight` (w-wide rows) of src_a and weight * src_a.
template <int64_t kD>
inline void chunk_vertical(const float* src_a, const float* src_b, const float* weight, int64_t w, int64_t D,
                           int64_t y0, int64_t y1, int64_t ca, int64_t cb, float* sa, float* sb) {
    if constexpr (kD > 0) D = kD;
    const int64_t n = (cb - ca) * D;
    for (int64_t j = y0; j <= y1; ++j) {
        const float* a = src_a + (j * w + ca) * D;
        if (weight) {
            for (int64_t x = 0; x < cb - ca; ++x) {
                const float iv = weight[j * w + ca + x];
                const float* ax = a + x * D;
                float* sax = sa + x * D;
                float* sbx = sb + x * D;
                if (j == y0) {  // the window's first row starts the sums
#pragma omp simd
                    for (int64_t d = 0; d < D; ++d) sax[d] = ax[d], sbx[d] = iv * ax[d];
                } else {
#pragma omp simd
                    for (int64_t d = 0; d < D; ++d) sax[d] += ax[d], sbx[d] += iv * ax[d];
                }
            }
        } else {
            const float* b = src_b + (j * w + ca) * D;
            if (j == y0) {
                std::copy(a, a + n, sa);
                std::copy(b, b + n, sb);
            } else {
#pragma omp simd
                for (int64_t i = 0; i < n; ++i) sa[i] += a[i], sb[i] += b[i];
            }
        }
    }
}

// The vertical sums of chunk_vertical moved one row down: + row `enter`, - row `leave` (either
// -1 where the window is clipped at the image's edge and keeps that row or gains none).
template <int64_t kD>
inline void chunk_slide(const float* src_a, const float* src_b, const float* weight, int64_t w, int64_t D,
                        int64_t enter, int64_t leave, int64_t ca, int64_t cb, float* sa, float* sb) {
    if constexpr (kD > 0) D = kD;
    for (const int64_t j : {enter, leave}) {
        if (j < 0) continue;
        const float sign = j == enter ? 1.0f : -1.0f;
        const float* a = src_a + (j * w + ca) * D;
        if (weight) {
            for (int64_t x = 0; x < cb - ca; ++x) {
                const float iv = sign * weight[j * w + ca + x];
                const float* ax = a + x * D;
                float* sax = sa + x * D;
                float* sbx = sb + x * D;
#pragma omp simd
                for (int64_t d = 0; d < D; ++d) sax[d] += sign * ax[d], sbx[d] += iv * ax[d];
            }
        } else {
            const float* b = src_b + (j * w + ca) * D;
            const int64_t n = (cb - ca) * D;
#pragma omp simd
            for (int64_t i = 0; i < n; ++i) sa[i] += sign * a[i], sb[i] += sign * b[i];
        }
    }
}

// A register of floats (vreg) or one float, loaded and stored alike.
template <typename V>
inline V load_v(const float* p) {
    if constexpr (std::is_same_v<V, float>) return *p;
    else return load_reg(p);
}
inline void store_v(float* p, float v) { *p = v; }
inline void store_v(float* p, vreg v) { store_reg(p, v); }

// The window means of pixel x (chunk from column xa, buffers from column ca) over columns
// [x - r, x + r] clipped to [0, w) of sa and sb (chunk columns of D values), times `inv`, for
// the disparities from d (a register of them, V = vreg, or one, V = float): ma, mb. The sums ha,
// hb run along the chunk as the vertical ones run down it: summed directly every kGuidedRows
// pixels, slid by one column in between (+ column x + r, then - column x - r - 1).
template <typename V>
inline void chunk_horizontal(const float* sa, const float* sb, int64_t D, int64_t d, int64_t x, int64_t xa,
                             int64_t ca, int64_t r, int64_t w, float inv, float* ha, float* hb, V& ma, V& mb) {
    V a, b;
    if ((x - xa) % kGuidedRows == 0) {
        const int64_t x0 = std::max(x - r, int64_t{0}) - ca, x1 = std::min(x + r, w - 1) - ca;
        a = load_v<V>(sa + x0 * D + d), b = load_v<V>(sb + x0 * D + d);
        for (int64_t i = x0 + 1; i <= x1; ++i) a += load_v<V>(sa + i * D + d), b += load_v<V>(sb + i * D + d);
    } else {
        a = load_v<V>(ha + d), b = load_v<V>(hb + d);
        if (x + r < w) a += load_v<V>(sa + (x + r - ca) * D + d), b += load_v<V>(sb + (x + r - ca) * D + d);
        if (x - r - 1 >= 0) a -= load_v<V>(sa + (x - r - 1 - ca) * D + d), b -= load_v<V>(sb + (x - r - 1 - ca) * D + d);
    }
    store_v(ha + d, a), store_v(hb + d, b);
    ma = a * inv, mb = b * inv;
}

// kD > 0: D known at compile time (96 and 48 here), so every per-pixel loop over the disparities
// has a fixed trip count (the per-pixel steps are short). Inside a parallel region, the threads
// share out the (2 r + 1)^2 window means of two planes of (h, w, D) (src_a and src_b, or with
// `weight` src_a and weight * src_a), clipped to the image, and call emit(y, x, d, mean_a,
// mean_b) for every pixel and register of kRegLanes disparities from d (then single ones past
// the last whole register), the means in registers: per chunk and block of rows, vertical sums
// summed directly at the block's first row and slid below it, then each pixel's horizontal
// window and its reader in one pass over D.
template <int64_t kD, typename Emit>
void window_means(const float* src_a, const float* src_b, const float* weight, int64_t h, int64_t w, int64_t D,
                  int64_t r, Emit&& emit) {
    if constexpr (kD > 0) D = kD;
    const int64_t chunks = (w + kGuidedChunk - 1) / kGuidedChunk, row_blocks = (h + kGuidedRows - 1) / kGuidedRows;
    std::vector<float> sa((kGuidedChunk + 2 * r) * D), sb(sa.size()), ha(D), hb(D);
#pragma omp for collapse(2) schedule(static)
    for (int64_t yb = 0; yb < row_blocks; ++yb) {
        for (int64_t c = 0; c < chunks; ++c) {
            const int64_t xa = c * kGuidedChunk, xb = std::min(xa + kGuidedChunk, w);
            const int64_t ca = std::max(xa - r, int64_t{0}), cb = std::min(xb + r, w);
            for (int64_t y = yb * kGuidedRows; y < std::min((yb + 1) * kGuidedRows, h); ++y) {
                const int64_t y0 = std::max(y - r, int64_t{0}), y1 = std::min(y + r, h - 1);
                if (y == yb * kGuidedRows)
                    chunk_vertical<kD>(src_a, src_b, weight, w, D, y0, y1, ca, cb, sa.data(), sb.data());
                else
                    chunk_slide<kD>(src_a, src_b, weight, w, D, y + r < h ? y + r : -1, y - r - 1, ca, cb, sa.data(),
                                    sb.data());
                const float vertical_inv = 1.0f / static_cast<float>(y1 - y0 + 1);
                for (int64_t x = xa; x < xb; ++x) {
                    const int64_t x0 = std::max(x - r, int64_t{0}), x1 = std::min(x + r, w - 1);
                    const float inv = vertical_inv / static_cast<float>(x1 - x0 + 1);
                    int64_t d = 0;
                    for (; d + kRegLanes <= D; d += kRegLanes) {
                        vreg ma, mb;
                        chunk_horizontal(sa.data(), sb.data(), D, d, x, xa, ca, r, w, inv, ha.data(), hb.data(), ma, mb);
                        emit(y, x, d, ma, mb);
                    }
                    for (; d < D; ++d) {  // D off a multiple of the register width
                        float ma, mb;
                        chunk_horizontal(sa.data(), sb.data(), D, d, x, xa, ca, r, w, inv, ha.data(), hb.data(), ma, mb);
                        emit(y, x, d, ma, mb);
                    }
                }
            }
        }
    }
}

template <int64_t kD>
void guided_mix_d(const float* quarter, const float* guide, int64_t B, int64_t h, int64_t w, int64_t D,
                  const int64_t* radii, const float* gains, int64_t n, float eps, float* coarse) {
    if constexpr (kD > 0) D = kD;
    const int64_t plane = h * w * D;
    // a and b are written in full before they are read: left uninitialised (zeroing 2 x 11.5 MB
    // at KITTI size is a pass of its own)
    std::unique_ptr<float[]> a(new float[plane]), b(new float[plane]);
    std::vector<float> mean_i(h * w), var_i(h * w);
    for (int64_t bb = 0; bb < B; ++bb) {
        const float* p = quarter + bb * plane;
        const float* I = guide + bb * h * w;
        float* out = coarse + bb * plane;
        for (int64_t k = 0; k < n; ++k) {
            const int64_t r = radii[k];
            const float g = gains[k];
            guide_moments(I, h, w, r, mean_i.data(), var_i.data());
            // the per-pixel steps capture pointers and sizes by value: no reloads through references
            float *ap = a.get(), *bp = b.get();
            const float *mean_ip = mean_i.data(), *var_ip = var_i.data();
#pragma omp parallel
            {
                // a and b from ma = mean(p), mb = mean(I p)
                window_means<kD>(p, nullptr, I, h, w, D, r, [=](int64_t y, int64_t x, int64_t d, auto ma, auto mb) {
                    const float mi = mean_ip[y * w + x], denom = var_ip[y * w + x] + eps;
                    const auto av = (mb - mi * ma) / denom;
                    store_v(ap + (y * w + x) * D + d, av);
                    store_v(bp + (y * w + x) * D + d, ma - av * mi);
                });
                // q from ma = mean(a), mb = mean(b) (the loop's implicit barrier: a and b are complete)
                window_means<kD>(ap, bp, nullptr, h, w, D, r, [=](int64_t y, int64_t x, int64_t d, auto ma, auto mb) {
                    using V = decltype(ma);
                    const float iv = I[y * w + x];
                    float* ox = out + (y * w + x) * D + d;
                    const V q = g * (ma * iv + mb);
                    store_v(ox, k == 0 ? q : load_v<V>(ox) + q);
                });
            }
        }
    }
}

void guided_mix(const float* quarter, const float* guide, int64_t B, int64_t h, int64_t w, int64_t D,
                const int64_t* radii, const float* gains, int64_t n, float eps, float* coarse) {
    if (D == 96)
        guided_mix_d<96>(quarter, guide, B, h, w, D, radii, gains, n, eps, coarse);
    else if (D == 48)
        guided_mix_d<48>(quarter, guide, B, h, w, D, radii, gains, n, eps, coarse);
    else
        guided_mix_d<0>(quarter, guide, B, h, w, D, radii, gains, n, eps, coarse);
}

}  // namespace

extern "C" {

void mscv_box_mix(const float* quarter, int64_t B, int64_t h, int64_t w, int64_t D, const int64_t* radii,
                  const float* gains, int64_t n, float* coarse) {
    box_mix(quarter, B, h, w, D, radii, gains, n, coarse);
}

void mscv_guided_mix(const float* quarter, const float* guide, int64_t B, int64_t h, int64_t w, int64_t D,
                     const int64_t* radii, const float* gains, int64_t n, float eps, float* coarse) {
    guided_mix(quarter, guide, B, h, w, D, radii, gains, n, eps, coarse);
}

}  // extern "C"
