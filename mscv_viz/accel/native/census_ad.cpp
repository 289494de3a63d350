// The traditional cost volume: census (Hamming) and AD-U / AD-V costs, stored planar
// (census_ad_planar) or reduced on the fly by the first 1x1 convolution (census_ad_reduce).

#include "vec.h"

namespace {

// Census (5x5, Hamming) and AD-U / AD-V volumes straight into the planar (B, H, W, 3, D) buffer.
//
// Same rules as ops.census / ops.absdiff / ops.shift: bit i of the code is [centre > neighbour i]
// for the 24 neighbours in raster order, the image replicated outward; the partner of left
// column x at disparity d is right column max(x - d, 0). Writes [b, y, x, k, d] for y < h,
// x < w of a buffer whose rows are Hb x Wb pixels (the caller pads the rest).

// Codes of kRegLanes pixels at once, from the 5 rows around y copied with 2 replicated columns
// either side (and a vector of slack): the neighbours are plain vector loads, no clamping.
void census_codes(const float* img, int64_t h, int64_t w, uint32_t* codes) {
    constexpr int64_t L = kRegLanes;
    const int64_t stride = w + 4 + L;
#pragma omp parallel
    {
        std::vector<float> rows(5 * stride);
#pragma omp for schedule(static)
        for (int64_t y = 0; y < h; ++y) {
            for (int64_t dy = 0; dy < 5; ++dy) {
                const float* src = img + std::min(std::max(y + dy - 2, int64_t{0}), h - 1) * w;
                float* dst = rows.data() + dy * stride;
                for (int64_t i = 0; i < stride; ++i) dst[i] = src[std::min(std::max(i - 2, int64_t{0}), w - 1)];
            }
            for (int64_t x0 = 0; x0 < w; x0 += L) {
                const vreg centre = load_reg(rows.data() + 2 * stride + x0 + 2);
                vregu code{};
                uint32_t bit = 1;
                for (int64_t dy = 0; dy < 5; ++dy)
                    for (int64_t dx = 0; dx < 5; ++dx) {
                        if (dy == 2 && dx == 2) continue;
                        code |= reinterpret_cast<vregu>(centre > load_reg(rows.data() + dy * stride + x0 + dx)) & bit;
                        bit <<= 1;
                    }
                alignas(64) uint32_t lanes[L];
                std::memcpy(lanes, &code, sizeof code);
                for (int64_t i = 0; i < std::min(L, w - x0); ++i) codes[y * w + x0 + i] = lanes[i];
            }
        }
    }
}

template <typename T>
void census_ad_planar(const float* yl, const float* ul, const float* vl, const float* yr, const float* ur,
                      const float* vr, int64_t B, int64_t h, int64_t w, int64_t D, T* out, int64_t Hb, int64_t Wb) {
    std::vector<uint32_t> code_l(h * w), code_r(h * w);
    for (int64_t b = 0; b < B; ++b) {
        const int64_t off = b * h * w;
        census_codes(yl + off, h, w, code_l.data());
        census_codes(yr + off, h, w, code_r.data());
        T* ob = out + b * Hb * Wb * 3 * D;
#pragma omp parallel
        {
            // Right row reversed and padded with its first column: partner of x at d is rev[w - 1 - x + d].
            std::vector<uint32_t> rc(w + D);
            std::vector<float> ru(w + D), rv(w + D);
#pragma omp for schedule(static)
            for (int64_t y = 0; y < h; ++y) {
                const int64_t row = off + y * w;
                for (int64_t j = 0; j < w + D; ++j) {
                    const int64_t xr = std::max(w - 1 - j, int64_t{0});
                    rc[j] = code_r[y * w + xr];
                    ru[j] = ur[row + xr];
                    rv[j] = vr[row + xr];
                }
                for (int64_t x = 0; x < w; ++x) {
                    const uint32_t cl = code_l[y * w + x];
                    const float u = ul[row + x], v = vl[row + x];
                    const int64_t j0 = w - 1 - x;
                    T* px = ob + (y * Wb + x) * 3 * D;
#pragma omp simd
                    for (int64_t d = 0; d < D; ++d) store(px, d, static_cast<float>(__builtin_popcount(cl ^ rc[j0 + d])));
#pragma omp simd
                    for (int64_t d = 0; d < D; ++d) store(px, D + d, std::fabs(ru[j0 + d] - u));
#pragma omp simd
                    for (int64_t d = 0; d < D; ++d) store(px, 2 * D + d, std::fabs(rv[j0 + d] - v));
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// census_ad_reduce: the traditional volume's first 1x1 convolution (3 D costs -> O channels, the
// input normalisation folded into its weights) and the head's cost mix of the three volumes
// (sum_k mix_k vol_k), both straight from the census codes and the YUV pair: no volume in memory.
// Per kRegLanes pixels of a row, their 3 D costs go into an L1 tile, disparity-major (cost j of
// the lanes' pixels at tile + j L), which the mix and the convolution read there, where
// census_ad_planar writes 3 D floats a pixel for the convolution and the head's first pass to
// read back. The costs are census_ad_planar's (same rules and floats), j = k D + d its planar
// order. Writes rows y < h, columns x < w of channels-last (B, Hb, Wb, O) `out` and (B, Hb, Wb,
// D) `mix_out`. `weight` is (3 D, O), O a multiple of 4.

inline vregu popcount_lanes(vregu x) {  // AVX2 has no vector popcount: the SWAR sum of bits
    x = x - ((x >> 1) & 0x55555555u);
    x = (x & 0x33333333u) + ((x >> 2) & 0x33333333u);
    x = (x + (x >> 4)) & 0x0f0f0f0fu;
    x += x >> 8;
    return (x + (x >> 16)) & 0x3fu;
}

inline vregu load_regu(const uint32_t* p) {
    vregu v;
    std::memcpy(&v, p, sizeof v);
    return v;
}

inline vreg abs_lanes(vreg v) { return if_greater(vreg{}, v, -v, v); }

// kN outputs of the lanes' pixels: bias + sum_j tile[j] * weight_t[j][o], j in order; written to
// `out` (pixel i's at out + i * O). weight_t is (K, O) from the block's first output.
template <int kN>
inline void reduce_block(const float* tile, int64_t K, const float* weight_t, int64_t O, const float* bias,
                         int64_t lanes, float* out) {
    vreg acc[kN];
    for (int o = 0; o < kN; ++o) acc[o] = vreg{} + bias[o];
    for (int64_t j = 0; j < K; ++j) {
        const vreg t = load_reg(tile + j * kRegLanes);
        const float* wj = weight_t + j * O;
#pragma GCC unroll 16
        for (int o = 0; o < kN; ++o) acc[o] += t * wj[o];
    }
    alignas(64) float sums[kN][kRegLanes];
    for (int o = 0; o < kN; ++o) store_reg(sums[o], acc[o]);
    for (int64_t i = 0; i < lanes; ++i)
        for (int o = 0; o < kN; ++o) out[i * O + o] = sums[o][i];
}

void census_ad_reduce(const float* yl, const float* ul, const float* vl, const float* yr, const float* ur,
                      const float* vr, int64_t B, int64_t h, int64_t w, int64_t D, const float* weight,
                      const float* bias, int64_t O, const float* mix, float* out, float* mix_out, int64_t Hb,
                      int64_t Wb) {
    constexpr int64_t L = kRegLanes;
    const int64_t K = 3 * D, padded = w + D + L;  // right rows: D columns before 0, L after w - 1
    std::vector<uint32_t> code_l(h * w), code_r(h * w);
    for (int64_t b = 0; b < B; ++b) {
        const int64_t off = b * h * w;
        census_codes(yl + off, h, w, code_l.data());
        census_codes(yr + off, h, w, code_r.data());
#pragma omp parallel
        {
            // Index D + x holds column x, clamped into [0, w): lane i's partner at disparity d is
            // column x0 + i - d, so the lanes read D + x0 - d onwards, one vector.
            std::vector<uint32_t> rc(padded), lc(w + L);
            std::vector<float> ru(padded), rv(padded), lu(w + L), lv(w + L), tile(K * L), mixed(D * L);
#pragma omp for schedule(static)
            for (int64_t y = 0; y < h; ++y) {
                const int64_t row = off + y * w;
                for (int64_t j = 0; j < padded; ++j) {
                    const int64_t xr = std::min(std::max(j - D, int64_t{0}), w - 1);
                    rc[j] = code_r[y * w + xr], ru[j] = ur[row + xr], rv[j] = vr[row + xr];
                }
                for (int64_t x = 0; x < w + L; ++x) {  // lanes past w repeat column w - 1 (not stored)
                    const int64_t xl = std::min(x, w - 1);
                    lc[x] = code_l[y * w + xl], lu[x] = ul[row + xl], lv[x] = vl[row + xl];
                }
                for (int64_t x0 = 0; x0 < w; x0 += L) {
                    const int64_t lanes = std::min(L, w - x0);
                    const vregu cl = load_regu(lc.data() + x0);
                    const vreg u = load_reg(lu.data() + x0), v = load_reg(lv.data() + x0);
                    for (int64_t d = 0; d < D; ++d) {
                        const int64_t j = D + x0 - d;
                        const vreg census = __builtin_convertvector(popcount_lanes(cl ^ load_regu(rc.data() + j)), vreg);
                        const vreg ad_u = abs_lanes(load_reg(ru.data() + j) - u);
                        const vreg ad_v = abs_lanes(load_reg(rv.data() + j) - v);
                        store_reg(tile.data() + d * L, census);
                        store_reg(tile.data() + (D + d) * L, ad_u);
                        store_reg(tile.data() + (2 * D + d) * L, ad_v);
                        vreg m = census * mix[0];  // head_pool's order: census, then U, then V
                        m += ad_u * mix[1];
                        m += ad_v * mix[2];
                        store_reg(mixed.data() + d * L, m);
                    }
                    // the mix to pixel-major: L x L blocks transposed, the rest of D by lanes
                    float* mrow = mix_out + ((b * Hb + y) * Wb + x0) * D;
                    const int64_t d_vec = D / L * L;
                    for (int64_t d0 = 0; d0 < d_vec; d0 += L) {
                        vreg r[L];
                        for (int64_t i = 0; i < L; ++i) r[i] = load_reg(mixed.data() + (d0 + i) * L);
                        transpose_tile(r);
                        for (int64_t i = 0; i < lanes; ++i) store_reg(mrow + i * D + d0, r[i]);
                    }
                    for (int64_t d = d_vec; d < D; ++d)
                        for (int64_t i = 0; i < lanes; ++i) mrow[i * D + d] = mixed[d * L + i];
                    // the convolution, 12 outputs at a time (then 8 or 4): 12 independent sums keep
                    // both FMA pipes fed where 8 barely cover the FMA latency
                    float* orow = out + ((b * Hb + y) * Wb + x0) * O;
                    for (int64_t ob = 0; ob < O;) {
                        const int64_t nb = O - ob >= 12 ? 12 : O - ob >= 8 ? 8 : 4;
                        if (nb == 12) reduce_block<12>(tile.data(), K, weight + ob, O, bias + ob, lanes, orow + ob);
                        if (nb == 8) reduce_block<8>(tile.data(), K, weight + ob, O, bias + ob, lanes, orow + ob);
                        if (nb == 4) reduce_block<4>(tile.data(), K, weight + ob, O, bias + ob, lanes, orow + ob);
                        ob += nb;
                    }
                }
            }
        }
    }
}

}  // namespace

extern "C" {

void mscv_census_ad_planar_f32(const float* yl, const float* ul, const float* vl, const float* yr, const float* ur,
                               const float* vr, int64_t B, int64_t h, int64_t w, int64_t D, float* out, int64_t Hb,
                               int64_t Wb) {
    census_ad_planar(yl, ul, vl, yr, ur, vr, B, h, w, D, out, Hb, Wb);
}

void mscv_census_ad_planar_bf16(const float* yl, const float* ul, const float* vl, const float* yr, const float* ur,
                                const float* vr, int64_t B, int64_t h, int64_t w, int64_t D, uint16_t* out, int64_t Hb,
                                int64_t Wb) {
    census_ad_planar(yl, ul, vl, yr, ur, vr, B, h, w, D, out, Hb, Wb);
}

// O a multiple of 4; weight (3 D, O), as census_ad_reduce says.
void mscv_census_ad_reduce(const float* yl, const float* ul, const float* vl, const float* yr, const float* ur,
                           const float* vr, int64_t B, int64_t h, int64_t w, int64_t D, const float* weight,
                           const float* bias, int64_t O, const float* mix, float* out, float* mix_out, int64_t Hb,
                           int64_t Wb) {
    census_ad_reduce(yl, ul, vl, yr, ur, vr, B, h, w, D, weight, bias, O, mix, out, mix_out, Hb, Wb);
}

}  // extern "C"
