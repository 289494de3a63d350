// The soft-argmin head's first and last passes (head_pool, head_finish), the right view's
// soft-argmin, the left-right verdicts and the read-out (mode, edge-aware up-sampling, hole filling).

#include "vec.h"

namespace {

// Soft-argmin head (model.heads.SoftArgminHead with fixed gains) in three passes.
//
// base = sum_k a_k vol_k over census, AD-U, AD-V, correlation (bf16 or fp32 views with unit
// stride along d). head_pool: quarter = 2 x 2 mean of base. box_mix: coarse = the gains' sum of
// box means of quarter. head_finish: logits = correction(refined) + g0 * base + bilinear x2 of
// coarse, the expectation of softmax(logits) over d, and the right view's from the same logits,
// R[d, y, x'] = L[d, y, x' + d] for x' + d < w (the rest weigh exp(-1e4) = 0 in fp32).

// Cephes expf on a float or a vector (V = float, v16f or, without AVX-512, v8f): 2^n e^r with |r| <= ln2 / 2, degree-6
// polynomial, ~1 ulp. n rounds to nearest even by the 1.5 * 2^23 trick, exact for
// |x log2 e| < 2^22, which the clamp guarantees; the scalar form vectorises in `omp simd` loops.
template <typename V>
inline V exp_approx(V x) {
    const V lo = V{} - 87.3f, hi = V{} + 88.7f, magic = V{} + 12582912.0f;
    x = if_greater(lo, x, lo, x);
    x = if_greater(x, hi, hi, x);
    const V n = (x * 1.44269504088896341f + magic) - magic;
    const V r = x - n * 0.693359375f + n * 2.12194440e-4f;
    V p = V{} + 1.9875691500e-4f;
    p = p * r + 1.3981999507e-3f;
    p = p * r + 8.3334519073e-3f;
    p = p * r + 4.1665795894e-2f;
    p = p * r + 1.6666665459e-1f;
    p = p * r + 5.0000001201e-1f;
    p = p * r * r + r + 1.0f;
    return p * from_bits((to_int32(n) + 127) << 23);
}

struct HeadInputs {
    const void* ptr[5];     // census, AD-U, AD-V, correlation (or base alone), refined features
    int64_t stride[5][3];   // b, y, x in elements; the channel / disparity stride is 1
};

// Disparities [d0, d0 + kW) of one pixel: logits = bias + W^T refined + g0 * base, base =
// sum_k a_k vol_k over kV volumes (4, or 1 where the first pass wrote base itself). kW is a
// compile-time width, so the accumulators stay in registers.
template <typename T, int64_t kW, int kV>
inline void mix_chunk(const T* const* src, const float* feat, int64_t Cr, const float* weight_t, const float* bias,
                      const float* a, float g0, int64_t D, int64_t d0, float* lg) {
    float acc[kW];
#pragma omp simd
    for (int64_t j = 0; j < kW; ++j) acc[j] = bias[d0 + j];
    for (int64_t c = 0; c < Cr; ++c) {
        const float f = feat[c];
        const float* wc = weight_t + c * D + d0;
#pragma omp simd
        for (int64_t j = 0; j < kW; ++j) acc[j] += f * wc[j];
    }
#pragma omp simd
    for (int64_t j = 0; j < kW; ++j) {
        const int64_t d = d0 + j;
        float t = load(src[0], d) * a[0];
        if constexpr (kV == 4) {
            t += load(src[1], d) * a[1];
            t += load(src[2], d) * a[2];
            t += load(src[3], d) * a[3];
        }
        lg[d] = acc[j] + t * g0;
    }
}

// Pointers to pixel (b, y, x) of the five head inputs.
template <typename T>
inline void head_pixel(const HeadInputs& in, int64_t b, int64_t y, int64_t x, const T** src) {
    for (int m = 0; m < 5; ++m)
        src[m] = static_cast<const T*>(in.ptr[m]) + b * in.stride[m][0] + y * in.stride[m][1] + x * in.stride[m][2];
}

// base = sum_k a_k vol_k of one pixel, all D disparities.
template <typename T>
inline void cost_mix(const T* const* src, const float* a, int64_t D, float* base) {
#pragma omp simd
    for (int64_t d = 0; d < D; ++d) {
        float t = load(src[0], d) * a[0];
        t += load(src[1], d) * a[1];
        t += load(src[2], d) * a[2];
        t += load(src[3], d) * a[3];
        base[d] = t;
    }
}

// The head's first pass: quarter = 2 x 2 mean of base (the coarse windows' input), and with
// `base_out` base itself, (B, H, W, D), for the last pass to read in place of the four volumes:
// in fp32 one write and one read of base move half the bytes of reading four volumes again
// (bf16 volumes are each half of base, so there the last pass recomputes it).
template <typename T>
void head_pool(const HeadInputs& in, int64_t B, int64_t H, int64_t W, int64_t D, const float* a, float* quarter,
               float* base_out) {
    const int64_t H2 = H / 2, W2 = W / 2;
#pragma omp parallel
    {
        std::vector<float> base(D), acc(D);
#pragma omp for collapse(2) schedule(static)
        for (int64_t b = 0; b < B; ++b) {
            for (int64_t qy = 0; qy < H2; ++qy) {
                for (int64_t qx = 0; qx < W2; ++qx) {
                    for (int k = 0; k < 4; ++k) {
                        const T* src[5];
                        const int64_t y = 2 * qy + k / 2, x = 2 * qx + k % 2;
                        head_pixel(in, b, y, x, src);
                        float* dst = base_out ? base_out + ((b * H + y) * W + x) * D : k == 0 ? acc.data() : base.data();
                        cost_mix(src, a, D, dst);
                        if (k == 0 && base_out)
#pragma omp simd
                            for (int64_t d = 0; d < D; ++d) acc[d] = dst[d];
                        if (k > 0)
#pragma omp simd
                            for (int64_t d = 0; d < D; ++d) acc[d] += dst[d];
                    }
                    float* q = quarter + ((b * H2 + qy) * W2 + qx) * D;
#pragma omp simd
                    for (int64_t d = 0; d < D; ++d) q[d] = acc[d] / 4.0f;
                }
            }
        }
    }
}


// Source taps of exact 2x bilinear up-sampling, align_corners=False (PyTorch's rule).
inline void upsample_taps(int64_t i, int64_t n_in, int64_t& i0, int64_t& i1, float& w1) {
    const float src = std::max(0.5f * (static_cast<float>(i) + 0.5f) - 0.5f, 0.0f);
    i0 = static_cast<int64_t>(src);
    i1 = i0 + (i0 < n_in - 1 ? 1 : 0);
    w1 = src - static_cast<float>(i0);
}

inline float softargmin(const float* lg, int64_t D) {
    // Maximum by 16-lane vectors (a scalar max chain waits 4 cycles per element: half the time).
    float m = lg[0];
    int64_t d_vec = 0;
    if (D >= 16) {
        v16f vm = load16(lg);
        for (d_vec = 16; d_vec + 16 <= D; d_vec += 16) {
            const v16f v = load16(lg + d_vec);
            vm = if_greater(vm, v, vm, v);
        }
        for (int i = 0; i < 16; ++i) m = std::max(m, vm[i]);
    }
    for (int64_t d = d_vec; d < D; ++d) m = std::max(m, lg[d]);
    float total = 0.0f, moment = 0.0f;
#pragma omp simd reduction(+ : total, moment)
    for (int64_t d = 0; d < D; ++d) {
        const float e = exp_approx<float>(lg[d] - m);
        total += e;
        moment += e * static_cast<float>(d);
    }
    return moment / total;
}

// Whether any lane of v is above t.
inline bool any_above(vreg v, float t) {
#if defined(__AVX__) && !defined(__AVX512F__)
    return _mm256_movemask_ps(_mm256_cmp_ps(v, _mm256_set1_ps(t), _CMP_GT_OQ)) != 0;
#else
    bool any = false;
    for (int i = 0; i < kRegLanes; ++i) any |= v[i] > t;
    return any;
#endif
}

// Below this logit gap to its pixel's largest, a soft-argmin term is left out: exp(-24) < 4e-11,
// so even all 95 others together stay under half an ulp of the sum, which the largest term makes
// at least 1 (the float sums come out the same or one ulp apart). Most of a sharp cost curve is
// that far below its peak (docs/speed.md counts the registers that skip).
constexpr float kNegligibleGap = -24.0f;

// Soft-argmin of 16 pixels at once, one per lane: their logit for disparity d is the vector at
// t + d * step (a block transposed to disparity-major, or its skewed diagonal for the right view),
// so the max and the sums over d are vertical: no horizontal reductions. The 16 lanes are
// 16 / kRegLanes registers side by side (a 16-lane vector lives in memory without AVX-512).
// A register whose lanes are all kNegligibleGap or more below their maxima skips its exps.
inline v16f softargmin_lanes(const float* t, int64_t D, int64_t step) {
    constexpr int kH = 16 / kRegLanes;
    vreg m[kH], total[kH], moment[kH];
    for (int h = 0; h < kH; ++h) {
        m[h] = load_reg(t + h * kRegLanes);
        total[h] = moment[h] = vreg{};
    }
    for (int64_t d = 1; d < D; ++d)
#pragma GCC unroll 2
        for (int h = 0; h < kH; ++h) {
            const vreg v = load_reg(t + d * step + h * kRegLanes);
            m[h] = if_greater(m[h], v, m[h], v);
        }
    vreg dv{};
    for (int64_t d = 0; d < D; ++d) {
#pragma GCC unroll 2
        for (int h = 0; h < kH; ++h) {
            const vreg x = load_reg(t + d * step + h * kRegLanes) - m[h];
            if (!any_above(x, kNegligibleGap)) continue;
            const vreg e = exp_approx(x);
            total[h] += e;
            moment[h] += e * dv;
        }
        dv += 1.0f;
    }
    alignas(64) float r[16];
    for (int h = 0; h < kH; ++h) store_reg(r + h * kRegLanes, moment[h] / total[h]);
    return load16(r);
}

// The right view's soft-argmin of one transposed row over its first w columns: R[x'][d] =
// T[d][x' + d], NEG_LOGIT past w (written here), 16 right pixels per vector. T's rows hold at
// least w rounded up to 16, plus D + 16 values.
constexpr float kNegLogit = -1e4f;  // ops.consistency.NEG_LOGIT

inline void right_row(float* t, int64_t D, int64_t t_stride, int64_t w, float* right) {
    for (int64_t d = 0; d < D; ++d) std::fill(t + d * t_stride + w, t + (d + 1) * t_stride, kNegLogit);
    for (int64_t xa = 0; xa < w; xa += kLanes) {
        const v16f r = softargmin_lanes(t + xa, D, t_stride + 1);  // T[d][x' + d]
        for (int64_t i = 0; i < std::min(kLanes, w - xa); ++i) right[xa + i] = r[i];
    }
}

// The mode read-out of one pixel's D logits (mode_disparity below): the first largest logit's bin
// (torch.argmax's rule), then the softmax over the bins within `radius` of it (clipped to [0, D))
// and its expectation. The window's largest logit is that bin's, so it is the softmax's shift.
// The expectation of the softmax of lg[d * step] over the bins within `radius` of `best`
// (clipped to [0, D)), shifted by m, the largest of them.
inline float window_expectation(const float* lg, int64_t step, int64_t D, int64_t best, float m, int64_t radius) {
    const int64_t d0 = std::max(best - radius, int64_t{0}), d1 = std::min(best + radius, D - 1);
    float total = 0.0f, moment = 0.0f;
    for (int64_t d = d0; d <= d1; ++d) {
        const float e = std::exp(lg[d * step] - m);
        total += e;
        moment += e * static_cast<float>(d);
    }
    return moment / total;
}

inline float mode_of(const float* lg, int64_t D, int64_t radius) {
    float m = lg[0];
    int64_t best = 0;
    for (int64_t d = 1; d < D; ++d)
        if (lg[d] > m) m = lg[d], best = d;
    return window_expectation(lg, 1, D, best, m, radius);
}

// mode_of for 16 pixels of disparity-major t (pixel i's bin d at t[d * step + i]): the largest
// bin by lanes (a strict compare keeps the first, as mode_of does), then each lane's window
// summed by the same window_expectation: the same floats in the same order.
inline void mode_lanes(const float* t, int64_t D, int64_t step, int64_t radius, float* out) {
    constexpr int kH = 16 / kRegLanes;
    vreg m[kH], best[kH];
    for (int h = 0; h < kH; ++h) m[h] = load_reg(t + h * kRegLanes), best[h] = vreg{};
    vreg dv{};
    for (int64_t d = 1; d < D; ++d) {
        dv += 1.0f;
#pragma GCC unroll 2
        for (int h = 0; h < kH; ++h) {
            const vreg v = load_reg(t + d * step + h * kRegLanes);
            best[h] = if_greater(v, m[h], dv, best[h]);
            m[h] = if_greater(v, m[h], v, m[h]);
        }
    }
    alignas(64) float top[16], bin[16];
    for (int h = 0; h < kH; ++h) store_reg(top + h * kRegLanes, m[h]), store_reg(bin + h * kRegLanes, best[h]);
    for (int i = 0; i < 16; ++i) out[i] = window_expectation(t + i, step, D, static_cast<int64_t>(bin[i]), top[i], radius);
}

// The head's last pass, one row at a time: logits = correction(refined) + g0 * base + bilinear x2
// (align_corners=False) of coarse, stored only where `logits` is given (the row otherwise lives
// in a per-thread buffer), then the row transposed to disparity-major T[d][x] for the left
// view's soft-argmin (16 pixels per vector, vertical) and, for rows y < h when w > 0, the right
// view's over the extent h x w: R[x'][d] = T[d][x' + d], NEG_LOGIT past w
// (ops.consistency.right_view_logits); where `mode` is given, each pixel's mode_of read from the
// row while it is in cache (so the read-out needs no logits in memory). The volumes' bf16 reads
// are cheaper than fp32 logits.

template <typename T, int kV>
void head_finish(const HeadInputs& in, int64_t B, int64_t H, int64_t W, int64_t D, int64_t Cr, const float* weight_t,
                 const float* bias, const float* a, float g0, const float* coarse, float* logits, float* disparity,
                 int64_t h, int64_t w, float* right, int64_t mode_radius, float* mode) {
    const int64_t H2 = H / 2, W2 = W / 2;
    const int64_t W16 = (W + kLanes - 1) / kLanes * kLanes, t_stride = W16 + D + kLanes;
#pragma omp parallel
    {
        std::vector<float> own_row(logits ? 0 : W * D), feat(Cr), t(D * t_stride);
#pragma omp for collapse(2) schedule(static)
        for (int64_t b = 0; b < B; ++b) {
            for (int64_t y = 0; y < H; ++y) {
                float* row = logits ? logits + (b * H + y) * W * D : own_row.data();
                int64_t y0, y1;
                float wy1;
                upsample_taps(y, H2, y0, y1, wy1);
                const float wy0 = 1.0f - wy1;
                for (int64_t x = 0; x < W; ++x) {
                    const T* src[5];
                    head_pixel(in, b, y, x, src);
                    for (int64_t c = 0; c < Cr; ++c) feat[c] = load(src[4], c);
                    float* lg = row + x * D;
                    int64_t d0 = 0;
                    // A whole 96- or 48-disparity row at once: independent accumulators hide
                    // the FMA latency that one 16-lane chunk at a time waits on (2x slower).
                    if (D == 96) mix_chunk<T, 96, kV>(src, feat.data(), Cr, weight_t, bias, a, g0, D, 0, lg);
                    if (D == 48) mix_chunk<T, 48, kV>(src, feat.data(), Cr, weight_t, bias, a, g0, D, 0, lg);
                    if (D == 96 || D == 48) d0 = D;
                    for (; d0 + kLanes <= D; d0 += kLanes)
                        mix_chunk<T, kLanes, kV>(src, feat.data(), Cr, weight_t, bias, a, g0, D, d0, lg);
                    for (; d0 < D; ++d0)
                        mix_chunk<T, 1, kV>(src, feat.data(), Cr, weight_t, bias, a, g0, D, d0, lg);
                    int64_t x0, x1;
                    float wx1;
                    upsample_taps(x, W2, x0, x1, wx1);
                    const float wx0 = 1.0f - wx1;
                    const float* c00 = coarse + ((b * H2 + y0) * W2 + x0) * D;
                    const float* c01 = coarse + ((b * H2 + y0) * W2 + x1) * D;
                    const float* c10 = coarse + ((b * H2 + y1) * W2 + x0) * D;
                    const float* c11 = coarse + ((b * H2 + y1) * W2 + x1) * D;
#pragma omp simd
                    for (int64_t d = 0; d < D; ++d)
                        lg[d] += wy0 * (wx0 * c00[d] + wx1 * c01[d]) + wy1 * (wx0 * c10[d] + wx1 * c11[d]);
                }
                transpose_row(row, W, D, t.data(), t_stride);
                const int64_t W_vec = W / kLanes * kLanes;
                float* out = disparity + (b * H + y) * W;
                for (int64_t xa = 0; xa < W_vec; xa += kLanes) store16(out + xa, softargmin_lanes(t.data() + xa, D, t_stride));
                for (int64_t x = W_vec; x < W; ++x) out[x] = softargmin(row + x * D, D);
                if (w > 0 && y < h) right_row(t.data(), D, t_stride, w, right + (b * h + y) * w);
                if (mode) {
                    float* mode_row = mode + (b * H + y) * W;
                    for (int64_t xa = 0; xa < W_vec; xa += kLanes)
                        mode_lanes(t.data() + xa, D, t_stride, mode_radius, mode_row + xa);
                    for (int64_t x = W_vec; x < W; ++x) mode_row[x] = mode_of(row + x * D, D, mode_radius);
                }
            }
        }
    }
}

// The right view's soft-argmin over the top-left h x w of (B, H, W, D) left-view logits, one row at
// a time (for heads whose last pass does not compute it): the row transposed to T[d][x] with
// NEG_LOGIT past w, then R[x'][d] = T[d][x' + d] 16 right pixels per vector.
void right_softargmin(const float* logits, int64_t B, int64_t H, int64_t W, int64_t h, int64_t w, int64_t D,
                      float* right) {
    const int64_t w16 = (w + kLanes - 1) / kLanes * kLanes, t_stride = w16 + D + kLanes;
#pragma omp parallel
    {
        std::vector<float> t(D * t_stride);
#pragma omp for collapse(2) schedule(static)
        for (int64_t b = 0; b < B; ++b) {
            for (int64_t y = 0; y < h; ++y) {
                transpose_row(logits + (b * H + y) * W * D, w, D, t.data(), t_stride);
                right_row(t.data(), D, t_stride, w, right + (b * h + y) * w);
            }
        }
    }
}

// ops.consistency.left_right_consistent over the extent h x w (left disparities (B, H, W), right
// (B, h, w)), nearest-neighbour up-sampled into the full-resolution (B, Hf, Wf) mask.
void lr_verdicts(const float* left, const float* right, int64_t B, int64_t H, int64_t W, int64_t h, int64_t w,
                 float threshold, int64_t Hf, int64_t Wf, uint8_t* consistent) {
#pragma omp parallel
    {
        std::vector<uint8_t> verdict(w);
#pragma omp for collapse(2) schedule(static)
        for (int64_t b = 0; b < B; ++b) {
            for (int64_t y = 0; y < h; ++y) {
                const float* drow = left + (b * H + y) * W;
                const float* rrow = right + (b * h + y) * w;
                for (int64_t x = 0; x < w; ++x) {
                    const float partner = std::nearbyint(static_cast<float>(x) - drow[x]);
                    const float clamped = std::min(std::max(partner, 0.0f), static_cast<float>(w - 1));
                    verdict[x] = partner >= 0.0f && std::fabs(drow[x] - rrow[static_cast<int64_t>(clamped)]) <= threshold;
                }
                for (int64_t fy = 2 * y; fy < std::min(2 * y + 2, Hf); ++fy) {
                    uint8_t* out = consistent + (b * Hf + fy) * Wf;
                    for (int64_t fx = 0; fx < Wf; ++fx) out[fx] = verdict[fx / 2];
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The read-out (ops.readout): from 1/2-resolution logits to a full-resolution disparity.
//
// mode_disparity: mode_of every pixel of (B, h, w, D) channels-last logits. Logits are finite
// here (torch.argmax would take a NaN as the largest).

void mode_disparity(const float* logits, int64_t pixels, int64_t D, int64_t radius, float* out) {
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < pixels; ++i) out[i] = mode_of(logits + i * D, D, radius);
}

// edge_aware_upsample: (B, h, w) disparity in 1/2-resolution px -> (B, 2h, 2w) full-resolution px,
// 2 x the bilinear x2 (align_corners=False) where the pixel's 3 x 3 half-resolution neighbourhood
// (clipped to the image) spans at most span_px / 2 and, where verdicts are given, is all
// consistent; 2 x the nearest half-resolution pixel elsewhere.
void edge_aware_upsample(const float* d, const uint8_t* consistent, int64_t B, int64_t h, int64_t w, float span_px,
                         float* out) {
    const int64_t H = 2 * h, W = 2 * w;
    std::vector<uint8_t> smooth(B * h * w);
#pragma omp parallel for collapse(2) schedule(static)
    for (int64_t b = 0; b < B; ++b)
        for (int64_t y = 0; y < h; ++y) {
            const float* db = d + b * h * w;
            const uint8_t* cb = consistent ? consistent + b * h * w : nullptr;
            const int64_t y0 = std::max(y - 1, int64_t{0}), y1 = std::min(y + 1, h - 1);
            for (int64_t x = 0; x < w; ++x) {
                const int64_t x0 = std::max(x - 1, int64_t{0}), x1 = std::min(x + 1, w - 1);
                float lo = db[y * w + x], hi = lo;
                bool ok = true;
                for (int64_t j = y0; j <= y1; ++j)
                    for (int64_t i = x0; i <= x1; ++i) {
                        const float v = db[j * w + i];
                        lo = std::min(lo, v), hi = std::max(hi, v);
                        if (cb && !cb[j * w + i]) ok = false;
                    }
                smooth[(b * h + y) * w + x] = ok && 2.0f * (hi - lo) <= span_px;
            }
        }
#pragma omp parallel for collapse(2) schedule(static)
    for (int64_t b = 0; b < B; ++b)
        for (int64_t Y = 0; Y < H; ++Y) {
            const float* db = d + b * h * w;
            int64_t ya, yb;
            float wy;
            upsample_taps(Y, h, ya, yb, wy);
            const float* ra = db + ya * w;
            const float* rb = db + yb * w;
            const uint8_t* srow = smooth.data() + (b * h + Y / 2) * w;
            float* o = out + (b * H + Y) * W;
            for (int64_t X = 0; X < W; ++X) {
                float v;
                if (srow[X / 2]) {
                    int64_t xa, xb;
                    float wx;
                    upsample_taps(X, w, xa, xb, wx);
                    const float top = (1.0f - wx) * ra[xa] + wx * ra[xb];
                    const float bottom = (1.0f - wx) * rb[xa] + wx * rb[xb];
                    v = (1.0f - wy) * top + wy * bottom;
                } else {
                    v = db[(Y / 2) * w + X / 2];
                }
                o[X] = 2.0f * v;
            }
        }
}

// ---------------------------------------------------------------------------------------------
// metrics.interpolation.fill_inconsistent: the KITTI devkit's background interpolation of the
// consistent pixels (valid: consistent, finite, >= 0), then the network's own disparity where
// that finds nothing. Values are only copied or min-ed: the result is bit-identical.

void fill_inconsistent(const float* disp, const uint8_t* consistent, int64_t H, int64_t W, float* out) {
    const float nan = std::numeric_limits<float>::quiet_NaN();
    std::vector<uint8_t> row_valid(H, 0);
#pragma omp parallel for schedule(static)
    for (int64_t y = 0; y < H; ++y) {
        const float* d = disp + y * W;
        const uint8_t* ok = consistent + y * W;
        float* o = out + y * W;
        float left = nan;  // last valid value at or left of x (NaN: none)
        for (int64_t x = 0; x < W; ++x) {
            const bool valid = ok[x] && std::isfinite(d[x]) && d[x] >= 0.0f;
            if (valid) left = d[x];
            o[x] = left;  // provisional: the left candidate
            if (valid) row_valid[y] = 1;
        }
        float right = nan;
        for (int64_t x = W - 1; x >= 0; --x) {
            const bool valid = ok[x] && std::isfinite(d[x]) && d[x] >= 0.0f;
            if (valid) {
                right = d[x];
                continue;
            }
            const float l = o[x];
            if (!std::isnan(l) && !std::isnan(right)) o[x] = std::min(l, right);
            else if (std::isnan(l)) o[x] = right;
        }
    }
    int64_t first = -1, last = -1;
    for (int64_t y = 0; y < H; ++y)
        if (row_valid[y]) {
            if (first < 0) first = y;
            last = y;
        }
    if (first >= 0) {
        for (int64_t y = 0; y < first; ++y) std::copy(out + first * W, out + (first + 1) * W, out + y * W);
        for (int64_t y = last + 1; y < H; ++y) std::copy(out + last * W, out + (last + 1) * W, out + y * W);
    }
#pragma omp parallel for schedule(static)
    for (int64_t i = 0; i < H * W; ++i)
        if (!std::isfinite(out[i])) out[i] = disp[i];
}

}  // namespace

extern "C" {

static HeadInputs head_inputs(const void* const* ptrs, const int64_t* strides) {
    HeadInputs in;
    for (int m = 0; m < 5; ++m) {
        in.ptr[m] = ptrs[m];
        for (int j = 0; j < 3; ++j) in.stride[m][j] = strides[3 * m + j];
    }
    return in;
}

void mscv_head_pool_f32(const void* const* ptrs, const int64_t* strides, int64_t B, int64_t H, int64_t W, int64_t D,
                        const float* a, float* quarter, float* base) {
    head_pool<float>(head_inputs(ptrs, strides), B, H, W, D, a, quarter, base);
}

void mscv_head_pool_bf16(const void* const* ptrs, const int64_t* strides, int64_t B, int64_t H, int64_t W, int64_t D,
                         const float* a, float* quarter, float* base) {
    head_pool<uint16_t>(head_inputs(ptrs, strides), B, H, W, D, a, quarter, base);
}

// n_volumes: 4 (census, AD-U, AD-V, correlation) or 1 (base, from head_pool; fp32 only).
void mscv_head_finish_f32(const void* const* ptrs, const int64_t* strides, int64_t n_volumes, int64_t B, int64_t H,
                          int64_t W, int64_t D, int64_t Cr, const float* weight_t, const float* bias, const float* a,
                          float g0, const float* coarse, float* logits, float* disparity, int64_t h, int64_t w,
                          float* right, int64_t mode_radius, float* mode) {
    const HeadInputs in = head_inputs(ptrs, strides);
    if (n_volumes == 1)
        head_finish<float, 1>(in, B, H, W, D, Cr, weight_t, bias, a, g0, coarse, logits, disparity, h, w, right,
                              mode_radius, mode);
    else
        head_finish<float, 4>(in, B, H, W, D, Cr, weight_t, bias, a, g0, coarse, logits, disparity, h, w, right,
                              mode_radius, mode);
}

void mscv_head_finish_bf16(const void* const* ptrs, const int64_t* strides, int64_t n_volumes, int64_t B, int64_t H,
                           int64_t W, int64_t D, int64_t Cr, const float* weight_t, const float* bias, const float* a,
                           float g0, const float* coarse, float* logits, float* disparity, int64_t h, int64_t w,
                           float* right, int64_t mode_radius, float* mode) {
    (void)n_volumes;  // bf16 volumes only: base is fp32
    head_finish<uint16_t, 4>(head_inputs(ptrs, strides), B, H, W, D, Cr, weight_t, bias, a, g0, coarse, logits,
                             disparity, h, w, right, mode_radius, mode);
}

void mscv_right_softargmin(const float* logits, int64_t B, int64_t H, int64_t W, int64_t h, int64_t w, int64_t D,
                           float* right) {
    right_softargmin(logits, B, H, W, h, w, D, right);
}

void mscv_lr_verdicts(const float* left, const float* right, int64_t B, int64_t H, int64_t W, int64_t h, int64_t w,
                      float threshold, int64_t Hf, int64_t Wf, uint8_t* consistent) {
    lr_verdicts(left, right, B, H, W, h, w, threshold, Hf, Wf, consistent);
}

void mscv_mode_disparity(const float* logits, int64_t pixels, int64_t D, int64_t radius, float* out) {
    mode_disparity(logits, pixels, D, radius, out);
}

void mscv_edge_aware_upsample(const float* d, const uint8_t* consistent, int64_t B, int64_t h, int64_t w,
                              float span_px, float* out) {
    edge_aware_upsample(d, consistent, B, h, w, span_px, out);
}

void mscv_fill_inconsistent(const float* disp, const uint8_t* consistent, int64_t H, int64_t W, float* out) {
    fill_inconsistent(disp, consistent, H, W, out);
}

}  // extern "C"
