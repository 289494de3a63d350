// Fused CPU kernels for MSCVNet inference: mscv_viz.accel.native builds and loads them, and
// mscv_viz.accel.operators registers each as a typed torch operator that checks its arguments.
//
// Each kernel replaces a sequence of PyTorch passes over a large tensor with one or two passes,
// and computes the same function as the PyTorch path it replaces (tests/accel/test_operators.py
// compares them). Plain C ABI, raw pointers to contiguous memory; bf16 is stored as uint16_t and
// converted with round-to-nearest-even like PyTorch. Threads: OpenMP, the same libgomp runtime
// (and thread count) PyTorch uses once it is loaded.

#if defined(__AVX__)
#include <immintrin.h>
#endif
#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <memory>
#include <numeric>
#include <type_traits>
#include <vector>

namespace {

inline float bf16_to_float(uint16_t v) {
    uint32_t bits = static_cast<uint32_t>(v) << 16;
    float f;
    std::memcpy(&f, &bits, 4);
    return f;
}

inline uint16_t float_to_bf16(float f) {
    uint32_t bits;
    std::memcpy(&bits, &f, 4);
    const uint32_t rounded = (bits + 0x7fffu + ((bits >> 16) & 1u)) >> 16;
    const uint32_t quiet_nan = (bits >> 16) | 0x40u;  // NaN stays NaN (branch-free: vectorises)
    return static_cast<uint16_t>((bits & 0x7fffffffu) > 0x7f800000u ? quiet_nan : rounded);
}

inline float load(const float* p, int64_t i) { return p[i]; }
inline float load(const uint16_t* p, int64_t i) { return bf16_to_float(p[i]); }
inline void store(float* p, int64_t i, float v) { p[i] = v; }
inline void store(uint16_t* p, int64_t i, float v) { p[i] = float_to_bf16(v); }

// GCC vector extension: 16 floats, lowered to AVX-512, AVX2 or SSE by -march (no intrinsics).
typedef float v16f __attribute__((vector_size(64)));

inline v16f load16(const float* p) {
    v16f v;
    std::memcpy(&v, p, sizeof v);
    return v;
}

inline void store16(float* p, v16f v) { std::memcpy(p, &v, sizeof v); }

typedef uint16_t v16u16 __attribute__((vector_size(32)));
typedef uint32_t v16u32 __attribute__((vector_size(64)));

inline v16f load16(const uint16_t* p) {  // bf16 -> float: the 16 bits become the high half
    v16u16 h;
    std::memcpy(&h, p, sizeof h);
    const v16u32 bits = __builtin_convertvector(h, v16u32) << 16;
    v16f v;
    std::memcpy(&v, &bits, sizeof v);
    return v;
}

// 16 floats -> bf16, round to nearest even: one instruction with AVX512-BF16 (which treats
// denormal inputs as zero), else the scalar rule above.
inline void store16(uint16_t* p, v16f v) {
#if defined(__AVX512BF16__)
    const __m256bh r = _mm512_cvtneps_pbh(reinterpret_cast<__m512>(v));
    std::memcpy(p, &r, 32);
#else
    alignas(64) float f[16];
    store16(f, v);
    for (int i = 0; i < 16; ++i) p[i] = float_to_bf16(f[i]);
#endif
}

typedef float v8f __attribute__((vector_size(32)));
inline v8f load8(const float* p) {  // blocks of 8 floats, any vector width
    v8f v;
    std::memcpy(&v, p, sizeof v);
    return v;
}
inline void store8(float* p, v8f v) { std::memcpy(p, &v, sizeof v); }

// One register's floats: 16 with AVX-512, else 8. Where a kernel keeps an array of accumulators,
// GCC holds 16-lane vectors on an AVX2 CPU in memory (a load and store per operation), so those
// loops use this width.
#if defined(__AVX512F__)
typedef v16f vreg;
inline vreg load_reg(const float* p) { return load16(p); }
inline vreg load_reg(const uint16_t* p) { return load16(p); }
inline void store_reg(float* p, vreg v) { store16(p, v); }
inline void store_reg(uint16_t* p, vreg v) { store16(p, v); }
#else
typedef v8f vreg;
typedef uint16_t v8u16 __attribute__((vector_size(16)));
typedef uint32_t v8u32 __attribute__((vector_size(32)));
inline vreg load_reg(const float* p) {
    vreg v;
    std::memcpy(&v, p, sizeof v);
    return v;
}
inline vreg load_reg(const uint16_t* p) {  // bf16 -> float, as load16
    v8u16 h;
    std::memcpy(&h, p, sizeof h);
    const v8u32 bits = __builtin_convertvector(h, v8u32) << 16;
    vreg v;
    std::memcpy(&v, &bits, sizeof v);
    return v;
}
inline void store_reg(float* p, vreg v) { std::memcpy(p, &v, sizeof v); }
inline void store_reg(uint16_t* p, vreg v) {
    for (int i = 0; i < 8; ++i) p[i] = float_to_bf16(v[i]);
}
#endif
constexpr int64_t kRegLanes = sizeof(vreg) / sizeof(float);
typedef uint32_t vregu __attribute__((vector_size(sizeof(vreg))));  // a register of uint32

// a > b ? t : f, lane by lane (float, 16 lanes, or 8 without AVX-512). Without AVX-512 GCC lowers
// a 16-lane compare and select one lane at a time, through the stack (docs/speed.md measures it),
// so there it works on the two 8-lane halves, which AVX2 compares and blends directly.
inline float if_greater(float a, float b, float t, float f) { return a > b ? t : f; }
inline v16f if_greater(v16f a, v16f b, v16f t, v16f f) {
#if defined(__AVX512F__)
    return a > b ? t : f;
#else
    v8f ah[2], bh[2], th[2], fh[2];
    std::memcpy(ah, &a, sizeof a), std::memcpy(bh, &b, sizeof b);
    std::memcpy(th, &t, sizeof t), std::memcpy(fh, &f, sizeof f);
    for (int i = 0; i < 2; ++i) th[i] = ah[i] > bh[i] ? th[i] : fh[i];
    std::memcpy(&t, th, sizeof t);
    return t;
#endif
}
#if !defined(__AVX512F__)
inline v8f if_greater(v8f a, v8f b, v8f t, v8f f) { return a > b ? t : f; }
#endif

// ---------------------------------------------------------------------------------------------
// GroupNorm (+ residual) (+ ReLU), in place, channels-last (N, P, C) memory.
//
// y = x * a_c + b_c (+ r), a_c = gamma_c / sqrt(var_g + eps), b_c = beta_c - mean_g a_c, where
// mean_g / var_g are the biased moments of sample n over its P pixels and the group's channels.
// One read for the moments (per-channel sums in fp32 over blocks of pixels, combined in double),
// one read-write for the affine map: PyTorch's group_norm then relu_ take one pass more.

constexpr int64_t kMomentBlock = 1024;  // pixels summed in fp32 before going into double

// Channel counts that are not a multiple of 16 (72, 36 here) are walked in "super-pixels" of
// lcm(C, 16) values (2 pixels of 72 channels, 4 of 36): whole vectors, the channel of a lane
// repeating with that period, instead of a scalar tail per pixel (2-3x slower at C = 72).
inline int64_t super_pixel(int64_t C) { return std::lcm(C, int64_t{16}); }

template <typename T, bool kResidual, bool kRelu>
void apply_affine(T* x, const T* residual, int64_t P, int64_t C, const float* a, const float* b) {
    const int64_t L = super_pixel(C), per = L / C, supers = P / per;
    std::vector<float> a_ext(L), b_ext(L);  // a, b repeated over the super-pixel
    for (int64_t i = 0; i < L; ++i) a_ext[i] = a[i % C], b_ext[i] = b[i % C];
#pragma omp parallel for schedule(static)
    for (int64_t sp = 0; sp < supers; ++sp) {
        T* row = x + sp * L;
        const T* rrow = kResidual ? residual + sp * L : nullptr;
        for (int64_t i = 0; i < L; i += kRegLanes) {  // a register at a time, one conversion each way
            vreg v = load_reg(row + i) * load_reg(a_ext.data() + i) + load_reg(b_ext.data() + i);
            if (kResidual) v += load_reg(rrow + i);
            if (kRelu) v = if_greater(v, vreg{}, v, vreg{});
            store_reg(row + i, v);
        }
    }
    for (int64_t i = supers * L; i < P * C; ++i) {  // the pixels after the last whole super-pixel
        float v = load(x, i) * a[i % C] + b[i % C];
        if (kResidual) v += load(residual, i);
        if (kRelu) v = v > 0.0f ? v : 0.0f;
        store(x, i, v);
    }
}

// Per-channel sums of v and v^2 over pixels [p0, p1) of (P, C) memory, added to sums[0..2C).
// kC > 0: the channel count known at compile time, so the fp32 accumulators stay in registers
// (a runtime C keeps them in memory, a store-to-load chain per pixel: 2-3x slower).
template <typename T, int kC>
void channel_moments(const T* x, int64_t C, int64_t p0, int64_t p1, double* sums) {
    if constexpr (kC > 0) {  // whole registers over super-pixels: kL / kRegLanes accumulators of each kind
        constexpr int64_t kL = std::lcm(int64_t{kC}, kRegLanes), kPer = kL / kC, kV = kL / kRegLanes;
        // kU super-pixels a step into kU sets of sums: at least 4 independent chains of each kind
        // (with one register a super-pixel, a single chain waits out the add latency per pixel)
        constexpr int64_t kU = kV >= 4 ? 1 : 4 / kV;
        vreg s[kU][kV], q[kU][kV];
#pragma GCC unroll 16
        for (int u = 0; u < kU; ++u)
#pragma GCC unroll 16
            for (int v = 0; v < kV; ++v) s[u][v] = q[u][v] = vreg{};
        const int64_t p_wide = p0 + (p1 - p0) / (kPer * kU) * (kPer * kU);
        for (int64_t p = p0; p < p_wide; p += kPer * kU) {
#pragma GCC unroll 4
            for (int u = 0; u < kU; ++u)
#pragma GCC unroll 16
                for (int v = 0; v < kV; ++v) {
                    const vreg val = load_reg(x + (p + u * kPer) * kC + kRegLanes * v);
                    s[u][v] += val;
                    q[u][v] += val * val;
                }
        }
        const int64_t p_end = p0 + (p1 - p0) / kPer * kPer;
        for (int64_t p = p_wide; p < p_end; p += kPer) {  // whole super-pixels left over
#pragma GCC unroll 16
            for (int v = 0; v < kV; ++v) {
                const vreg val = load_reg(x + p * kC + kRegLanes * v);
                s[0][v] += val;
                q[0][v] += val * val;
            }
        }
        for (int u = 1; u < kU; ++u)
            for (int v = 0; v < kV; ++v) s[0][v] += s[u][v], q[0][v] += q[u][v];
        for (int v = 0; v < kV; ++v)
            for (int i = 0; i < kRegLanes; ++i) {
                sums[(kRegLanes * v + i) % kC] += s[0][v][i];
                sums[kC + (kRegLanes * v + i) % kC] += q[0][v][i];
            }
        for (int64_t p = p_end; p < p1; ++p)  // pixels after the last whole super-pixel
            for (int64_t c = 0; c < kC; ++c) {
                const float v = load(x, p * kC + c);
                sums[c] += v;
                sums[kC + c] += static_cast<double>(v * v);
            }
        return;
    }
    const int64_t c_n = kC > 0 ? kC : C;
    float s_fixed[kC > 0 ? kC : 1], q_fixed[kC > 0 ? kC : 1];
    std::vector<float> s_heap(kC > 0 ? 0 : C), q_heap(kC > 0 ? 0 : C);
    float* s = kC > 0 ? s_fixed : s_heap.data();
    float* q = kC > 0 ? q_fixed : q_heap.data();
    for (int64_t c = 0; c < c_n; ++c) s[c] = q[c] = 0.0f;
    for (int64_t p = p0; p < p1; ++p) {
        const T* row = x + p * c_n;
#pragma omp simd
        for (int64_t c = 0; c < c_n; ++c) {
            const float v = load(row, c);
            s[c] += v;
            q[c] += v * v;
        }
    }
    for (int64_t c = 0; c < c_n; ++c) {
        sums[c] += s[c];
        sums[c_n + c] += q[c];
    }
}

template <typename T>
void channel_moments_any(const T* x, int64_t C, int64_t p0, int64_t p1, double* sums) {
    switch (C) {
        case 8: return channel_moments<T, 8>(x, C, p0, p1, sums);  // the thin network's 1/2-resolution layers
        case 16: return channel_moments<T, 16>(x, C, p0, p1, sums);
        case 24: return channel_moments<T, 24>(x, C, p0, p1, sums);  // the lite preset's U-Net
        case 32: return channel_moments<T, 32>(x, C, p0, p1, sums);
        case 48: return channel_moments<T, 48>(x, C, p0, p1, sums);
        case 36: return channel_moments<T, 36>(x, C, p0, p1, sums);
        case 64: return channel_moments<T, 64>(x, C, p0, p1, sums);
        case 72: return channel_moments<T, 72>(x, C, p0, p1, sums);
        case 96: return channel_moments<T, 96>(x, C, p0, p1, sums);
        case 144: return channel_moments<T, 144>(x, C, p0, p1, sums);
        default: return channel_moments<T, 0>(x, C, p0, p1, sums);
    }
}

// GroupNorm's per-channel affine map of sample n as scale[n C + c], shift[n C + c]: y = scale x +
// shift is group_norm(x) with gamma and beta (either may be null: 1 and 0).
template <typename T>
void group_norm_affine(const T* x, int64_t N, int64_t P, int64_t C, int64_t G, const float* gamma,
                       const float* beta, float eps, float* scale, float* shift) {
    const int64_t cpg = C / G;
    const int64_t blocks = (P + kMomentBlock - 1) / kMomentBlock;
    std::vector<double> sums(2 * C);
    for (int64_t n = 0; n < N; ++n) {
        const T* xn = x + n * P * C;
        std::fill(sums.begin(), sums.end(), 0.0);
#pragma omp parallel
        {
            std::vector<double> local(2 * C, 0.0);
#pragma omp for schedule(static)
            for (int64_t blk = 0; blk < blocks; ++blk)
                channel_moments_any(xn, C, blk * kMomentBlock, std::min(P, (blk + 1) * kMomentBlock), local.data());
#pragma omp critical
            for (int64_t c = 0; c < 2 * C; ++c) sums[c] += local[c];
        }
        for (int64_t g = 0; g < G; ++g) {
            double s = 0.0, q = 0.0;
            for (int64_t c = g * cpg; c < (g + 1) * cpg; ++c) {
                s += sums[c];
                q += sums[C + c];
            }
            const double count = static_cast<double>(P * cpg);
            const double mean = s / count;
            const double var = std::max(q / count - mean * mean, 0.0);
            const double rstd = 1.0 / std::sqrt(var + eps);
            for (int64_t c = g * cpg; c < (g + 1) * cpg; ++c) {
                const double a = (gamma ? gamma[c] : 1.0) * rstd;
                scale[n * C + c] = static_cast<float>(a);
                shift[n * C + c] = static_cast<float>((beta ? beta[c] : 0.0) - mean * a);
            }
        }
    }
}

template <typename T>
void group_norm_act(T* x, const T* residual, int64_t N, int64_t P, int64_t C, int64_t G, const float* gamma,
                    const float* beta, float eps, bool relu) {
    std::vector<float> scale(C), shift(C);
    for (int64_t n = 0; n < N; ++n) {  // each sample's pass right after its moments, while in cache
        T* xn = x + n * P * C;
        const T* rn = residual ? residual + n * P * C : nullptr;
        group_norm_affine(xn, 1, P, C, G, gamma, beta, eps, scale.data(), shift.data());
        const float *a = scale.data(), *b = shift.data();
        if (rn && relu) apply_affine<T, true, true>(xn, rn, P, C, a, b);
        else if (rn) apply_affine<T, true, false>(xn, rn, P, C, a, b);
        else if (relu) apply_affine<T, false, true>(xn, rn, P, C, a, b);
        else apply_affine<T, false, false>(xn, rn, P, C, a, b);
    }
}

// ---------------------------------------------------------------------------------------------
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
// Soft-argmin head (model.heads.SoftArgminHead with fixed gains) in three passes.
//
// base = sum_k a_k vol_k over census, AD-U, AD-V, correlation (bf16 or fp32 views with unit
// stride along d). head_pool: quarter = 2 x 2 mean of base. box_mix: coarse = the gains' sum of
// box means of quarter. head_finish: logits = correction(refined) + g0 * base + bilinear x2 of
// coarse, the expectation of softmax(logits) over d, and the right view's from the same logits,
// R[d, y, x'] = L[d, y, x' + d] for x' + d < w (the rest weigh exp(-1e4) = 0 in fp32).

typedef int32_t v16i32 __attribute__((vector_size(64)));

inline int32_t to_int32(float v) { return static_cast<int32_t>(v); }
inline v16i32 to_int32(v16f v) { return __builtin_convertvector(v, v16i32); }
inline float from_bits(int32_t b) {
    float f;
    std::memcpy(&f, &b, sizeof f);
    return f;
}
inline v16f from_bits(v16i32 b) {
    v16f f;
    std::memcpy(&f, &b, sizeof f);
    return f;
}
typedef int32_t v8i32 __attribute__((vector_size(32)));
inline v8i32 to_int32(v8f v) { return __builtin_convertvector(v, v8i32); }
inline v8f from_bits(v8i32 b) {
    v8f f;
    std::memcpy(&f, &b, sizeof f);
    return f;
}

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

constexpr int64_t kLanes = 16;  // fp32 lanes of an AVX-512 register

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

// In-register transpose of N rows of N floats (V: one register, N its lanes): log2 N rounds, each
// swapping the off-diagonal k x k blocks of every 2k x 2k block (k = N/2 .. 1), one two-source
// shuffle per row and round.
template <typename V>
inline void transpose_tile(V* r) {
    constexpr int kN = sizeof(V) / sizeof(float);
    using Index = decltype(to_int32(V{}));
#pragma GCC unroll 4
    for (int k = kN / 2; k >= 1; k /= 2) {
        Index keep_a, keep_b;
        for (int j = 0; j < kN; ++j) {
            keep_a[j] = (j & k) ? kN + j - k : j;
            keep_b[j] = (j & k) ? kN + j : j + k;
        }
#pragma GCC unroll 16
        for (int i = 0; i < kN; ++i) {
            if (i & k) continue;
            const V a = r[i], b = r[i + k];
            r[i] = __builtin_shuffle(a, b, keep_a);
            r[i + k] = __builtin_shuffle(a, b, keep_b);
        }
    }
}

#if defined(__AVX__) && !defined(__AVX512F__)
// The 8 x 8 transpose of AVX2 registers in 24 shuffles: pairs interleaved, then pairs of pairs,
// then 128-bit halves exchanged. GCC lowers each two-source shuffle of the generic transpose to
// two permutes and a blend here, three times the instructions.
inline void transpose_tile(v8f* r) {
    __m256 t[8], u[8];
    for (int i = 0; i < 8; i += 2) {
        t[i] = _mm256_unpacklo_ps(r[i], r[i + 1]);
        t[i + 1] = _mm256_unpackhi_ps(r[i], r[i + 1]);
    }
    for (int i = 0; i < 8; i += 4)
        for (int j = 0; j < 2; ++j) {
            u[i + 2 * j] = _mm256_shuffle_ps(t[i + j], t[i + j + 2], _MM_SHUFFLE(1, 0, 1, 0));
            u[i + 2 * j + 1] = _mm256_shuffle_ps(t[i + j], t[i + j + 2], _MM_SHUFFLE(3, 2, 3, 2));
        }
    for (int i = 0; i < 4; ++i) {
        r[i] = _mm256_permute2f128_ps(u[i], u[i + 4], 0x20);
        r[i + 4] = _mm256_permute2f128_ps(u[i], u[i + 4], 0x31);
    }
}
#endif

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

// Rows [0, 16) of pixel-major logits (pixel i at src + i * D) -> disparity-major t[d * t_stride + i],
// in register tiles (16 x 16 with AVX-512, else 8 x 8).
inline void transpose_block(const float* src, int64_t D, float* t, int64_t t_stride) {
    const int64_t d_vec = D / kRegLanes * kRegLanes;
    for (int64_t d0 = 0; d0 < d_vec; d0 += kRegLanes)
        for (int i0 = 0; i0 < 16; i0 += kRegLanes) {
            vreg r[kRegLanes];
#pragma GCC unroll 16
            for (int i = 0; i < kRegLanes; ++i) r[i] = load_reg(src + (i0 + i) * D + d0);
            transpose_tile(r);
#pragma GCC unroll 16
            for (int j = 0; j < kRegLanes; ++j) store_reg(t + (d0 + j) * t_stride + i0, r[j]);
        }
    for (int64_t d = d_vec; d < D; ++d)
        for (int i = 0; i < 16; ++i) t[d * t_stride + i] = src[i * D + d];
}

// Pixels [0, n) of a pixel-major row (pixel x at row + x D) into T[d][x] (row d at t + d t_stride).
inline void transpose_row(const float* row, int64_t n, int64_t D, float* t, int64_t t_stride) {
    const int64_t n_vec = n / kLanes * kLanes;
    for (int64_t x0 = 0; x0 < n_vec; x0 += kLanes) transpose_block(row + x0 * D, D, t + x0, t_stride);
    for (int64_t x = n_vec; x < n; ++x)  // the row's tail
        for (int64_t d = 0; d < D; ++d) t[d * t_stride + x] = row[x * D + d];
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
// torch.cat along channels of channels-last tensors: per pixel, each part's channels in turn.
// (PyTorch's cat takes ~4x a plain copy here for this layout.)

template <typename T>
void cat_channels(const void* const* parts, const int64_t* channels, int64_t n, int64_t pixels, T* out) {
    int64_t total = 0;
    for (int64_t k = 0; k < n; ++k) total += channels[k];
#pragma omp parallel for schedule(static)
    for (int64_t p = 0; p < pixels; ++p) {
        T* dst = out + p * total;
        for (int64_t k = 0; k < n; ++k) {
            const int64_t c_n = channels[k];
            const T* src = static_cast<const T*>(parts[k]) + p * c_n;
#pragma omp simd
            for (int64_t c = 0; c < c_n; ++c) dst[c] = src[c];
            dst += c_n;
        }
    }
}

// ---------------------------------------------------------------------------------------------
// 1D correlation volume (ops.correlation): out[b, y, x, d] = mean_c L[b, y, x, c] R[b, y, max(x - d, 0), c],
// channels-last in and out. Per row, the right features are laid out by channel with the row
// reversed and padded by its first column, so the partners of x for d0..d0+15 are 16
// consecutive floats: a broadcast-multiply-add per channel and 16 disparities.


template <int64_t kW>
inline void correlate_chunk(const float* fl, const float* rev, int64_t C, int64_t stride, int64_t j0, float inv_c,
                            float* out) {
    if constexpr (kW % 16 == 0) {
        // kW / 16 vector accumulators, fully unrolled: they stay in registers.
        constexpr int64_t kV = kW / 16;
        v16f acc[kV];
#pragma GCC unroll 8
        for (int64_t v = 0; v < kV; ++v) acc[v] = v16f{};
        for (int64_t c = 0; c < C; ++c) {
            const float* r = rev + c * stride + j0;
            const v16f f = v16f{} + fl[c];
#pragma GCC unroll 8
            for (int64_t v = 0; v < kV; ++v) acc[v] += f * load16(r + 16 * v);
        }
#pragma GCC unroll 8
        for (int64_t v = 0; v < kV; ++v) store16(out + 16 * v, acc[v] * inv_c);
    } else {
        float acc[kW] = {};
        for (int64_t c = 0; c < C; ++c) {
            const float f = fl[c];
            const float* r = rev + c * stride + j0;
            for (int64_t j = 0; j < kW; ++j) acc[j] += f * r[j];
        }
        for (int64_t j = 0; j < kW; ++j) out[j] = acc[j] * inv_c;
    }
}

// kP neighbouring pixels at once, an outer product over channels: disparities [d0, d0 + n) of
// each pixel lie in one window of kV registers of reversed-row floats, aligned to the register
// width and shared by the kP pixels (each offset by one), so a channel costs kV aligned loads
// and kP * kV multiply-adds. (Unaligned windows split most loads across cache lines: 2x
// slower.) The band is copied out from L1. With AVX-512 one block covers a whole 96- or
// 48-disparity band; AVX2 has 16 registers of 8 floats, which a 96-disparity band alone would
// fill 12 of (the accumulators spilling to the stack on every channel), so there each block
// covers 32 or 16 disparities.
template <typename T, int kP, int kV>
inline void correlate_block(const T* lrow, int64_t x0, int64_t d0, int64_t n, const float* rev, int64_t C,
                            int64_t stride, int64_t W, int64_t D, float inv_c, T* out) {
    vreg acc[kP][kV];
#pragma GCC unroll 8
    for (int p = 0; p < kP; ++p)
#pragma GCC unroll 8
        for (int v = 0; v < kV; ++v) acc[p][v] = vreg{};
    // the block's smallest reversed index, rounded down to a register
    const int64_t jstart = (W - 1 - (x0 + kP - 1) + d0) & ~(kRegLanes - 1);
    for (int64_t c = 0; c < C; ++c) {
        const float* r = rev + c * stride + jstart;
        vreg window[kV];
#pragma GCC unroll 8
        for (int v = 0; v < kV; ++v) window[v] = *reinterpret_cast<const vreg*>(r + kRegLanes * v);
#pragma GCC unroll 8
        for (int p = 0; p < kP; ++p) {
            const vreg f = vreg{} + load(lrow, (x0 + p) * C + c);
#pragma GCC unroll 8
            for (int v = 0; v < kV; ++v) acc[p][v] += f * window[v];
        }
    }
    alignas(64) float buf[kV * kRegLanes];
    for (int p = 0; p < kP; ++p) {
#pragma GCC unroll 8
        for (int v = 0; v < kV; ++v) store_reg(buf + kRegLanes * v, acc[p][v] * inv_c);
        const float* band = buf + (W - 1 - (x0 + p) + d0 - jstart);
        T* o = out + (x0 + p) * D + d0;
        int64_t d = 0;
        for (; d + kRegLanes <= n; d += kRegLanes) store_reg(o + d, load_reg(band + d));
        for (; d < n; ++d) store(o, d, band[d]);
    }
}

// One row of the correlation: lrow and rrow (W x C), into orow (W x D). rev (C x stride floats,
// 64-byte aligned), fl (C) and scratch (D) are the caller's buffers.
template <typename T>
void correlate_row(const T* lrow, const T* rrow, int64_t W, int64_t C, int64_t D, int64_t stride, float* rev,
                   float* fl, float* scratch, T* orow) {
    const float inv_c = 1.0f / static_cast<float>(C);
    constexpr int kP = 2;
    int64_t j0 = 0;
    if constexpr (std::is_same_v<T, float>) {  // 8 pixels x 8 channels a step, transposed in registers
        if (C % 8 == 0)
            for (; j0 + 8 <= W; j0 += 8)
                for (int64_t c0 = 0; c0 < C; c0 += 8) {
                    v8f r[8];  // r[i]: pixel W - 1 - (j0 + i), channels c0 .. c0 + 7
                    for (int i = 0; i < 8; ++i) r[i] = load8(rrow + (W - 1 - j0 - i) * C + c0);
                    transpose_tile(r);
                    for (int c = 0; c < 8; ++c) store8(rev + (c0 + c) * stride + j0, r[c]);
                }
    }
    for (int64_t j = j0; j < stride; ++j) {  // the rest pixel by pixel: its C channels one contiguous read
        const T* px = rrow + std::max(W - 1 - j, int64_t{0}) * C;
        for (int64_t c = 0; c < C; ++c) rev[c * stride + j] = load(px, c);
    }
    int64_t x = 0;
    // kV = ceil((n + kP - 1 + lanes - 1) / lanes): the band plus the alignment slack
#if defined(__AVX512F__)
    if (D == 96)
        for (; x + kP <= W; x += kP) correlate_block<T, kP, 7>(lrow, x, 0, D, rev, C, stride, W, D, inv_c, orow);
    if (D == 48)
        for (; x + kP <= W; x += kP) correlate_block<T, kP, 4>(lrow, x, 0, D, rev, C, stride, W, D, inv_c, orow);
#else
    if (D % 32 == 0)
        for (; x + kP <= W; x += kP)
            for (int64_t d0 = 0; d0 < D; d0 += 32)
                correlate_block<T, kP, 5>(lrow, x, d0, 32, rev, C, stride, W, D, inv_c, orow);
    if (D % 16 == 0)
        for (; x + kP <= W; x += kP)
            for (int64_t d0 = 0; d0 < D; d0 += 16)
                correlate_block<T, kP, 3>(lrow, x, d0, 16, rev, C, stride, W, D, inv_c, orow);
#endif
    for (; x < W; ++x) {
        for (int64_t c = 0; c < C; ++c) fl[c] = load(lrow, x * C + c);
        const int64_t j0 = W - 1 - x;
        int64_t d0 = 0;
        for (; d0 + kLanes <= D; d0 += kLanes) correlate_chunk<kLanes>(fl, rev, C, stride, j0 + d0, inv_c, scratch + d0);
        for (; d0 < D; ++d0) correlate_chunk<1>(fl, rev, C, stride, j0 + d0, inv_c, scratch + d0);
        T* o = orow + x * D;
#pragma omp simd
        for (int64_t d = 0; d < D; ++d) store(o, d, scratch[d]);
    }
}

// Rows of 64-byte multiples with room for a block's last aligned vector.
inline int64_t correlation_stride(int64_t W, int64_t D) { return (W + D + 32 + 15) & ~int64_t{15}; }

inline float* aligned64(std::vector<float>& storage) {
    return storage.data() + ((16 - (reinterpret_cast<uintptr_t>(storage.data()) / 4) % 16) % 16);
}

template <typename T>
void correlation(const T* left, const T* right, int64_t B, int64_t H, int64_t W, int64_t C, int64_t D, T* out) {
    const int64_t stride = correlation_stride(W, D);
#pragma omp parallel
    {
        std::vector<float> storage(C * stride + 16), fl(C), scratch(D);
        float* rev = aligned64(storage);
#pragma omp for collapse(2) schedule(static)
        for (int64_t b = 0; b < B; ++b)
            for (int64_t y = 0; y < H; ++y) {
                const int64_t row = (b * H + y) * W;
                correlate_row(left + row * C, right + row * C, W, C, D, stride, rev, fl.data(), scratch.data(),
                              out + row * D);
            }
    }
}

// correlation_head: the 1/2-resolution correlation without storing it, for its two readers: its
// 1x1 projection (O outputs, O a multiple of 8; weight_t (D, O), bias) into channels-last `proj`
// (B, H, W, O), and the head's base = mixed + a * correlation, written over `mixed` (B, H, W, D)
// (census_ad_reduce's mix of the other volumes), with base's 2 x 2 mean into `quarter` (B, H/2,
// W/2, D), head_pool's sums in head_pool's order. Two rows at a time per thread (the pool's
// pairs), each in L2 while it is read. H and W even.

void correlation_head(const float* left, const float* right, int64_t B, int64_t H, int64_t W, int64_t C, int64_t D,
                      const float* weight_t, const float* bias, int64_t O, float a, float* mixed, float* proj,
                      float* quarter) {
    const int64_t stride = correlation_stride(W, D), H2 = H / 2, W2 = W / 2;
    constexpr int64_t kPx = 4;  // pixels per projection step: 4 independent sums hide the FMA latency
#pragma omp parallel
    {
        std::vector<float> storage(C * stride + 16), fl(C), scratch(D), corr(2 * W * D);
        float* rev = aligned64(storage);
#pragma omp for collapse(2) schedule(static)
        for (int64_t b = 0; b < B; ++b)
            for (int64_t qy = 0; qy < H2; ++qy) {
                for (int64_t r = 0; r < 2; ++r) {
                    const int64_t row = (b * H + 2 * qy + r) * W;
                    float* c = corr.data() + r * W * D;
                    correlate_row(left + row * C, right + row * C, W, C, D, stride, rev, fl.data(), scratch.data(), c);
                    float* m = mixed + row * D;
                    for (int64_t i = 0; i < W * D; ++i) m[i] += c[i] * a;  // head_pool's t += v * a
                    for (int64_t x0 = 0; x0 < W; x0 += kPx) {
                        const int64_t n = std::min(kPx, W - x0);
                        const float* cp[kPx];  // past the row's end: its last pixel again (not stored)
                        for (int64_t p = 0; p < kPx; ++p) cp[p] = c + std::min(x0 + p, W - 1) * D;
                        for (int64_t o0 = 0; o0 < O; o0 += 8) {
                            v8f acc[kPx];
                            for (int64_t p = 0; p < kPx; ++p) acc[p] = load8(bias + o0);
                            for (int64_t d = 0; d < D; ++d) {
                                const v8f w = load8(weight_t + d * O + o0);
#pragma GCC unroll 4
                                for (int64_t p = 0; p < kPx; ++p) acc[p] += cp[p][d] * w;
                            }
                            for (int64_t p = 0; p < n; ++p) store8(proj + (row + x0 + p) * O + o0, acc[p]);
                        }
                    }
                }
                const float* b0 = mixed + (b * H + 2 * qy) * W * D;
                const float* b1 = b0 + W * D;
                float* q = quarter + (b * H2 + qy) * W2 * D;
                for (int64_t qx = 0; qx < W2; ++qx)
#pragma omp simd
                    for (int64_t d = 0; d < D; ++d) {
                        float acc = b0[2 * qx * D + d];
                        acc += b0[(2 * qx + 1) * D + d];
                        acc += b1[2 * qx * D + d];
                        acc += b1[(2 * qx + 1) * D + d];
                        q[qx * D + d] = acc / 4.0f;
                    }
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

// ---------------------------------------------------------------------------------------------
// The network's input preparation in one pass over the pair (MSCVNet._prepare_inputs): replicate
// padding of each (B, 3, H, W) image (any strides) to (Hp, Wp), the normalised full-resolution
// input (x - mean) / std of both views, their 2 x 2 means, the means' BT.601 YUV planes and the
// normalised left means. The same arithmetic, in the same order, as the PyTorch path.
//
// Outputs (channels-last unless said): full (2B, Hp, Wp, 3) in T, views left then right;
// half (2B, Hp/2, Wp/2, 3) fp32; yuv (2B, 3, Hp/2, Wp/2) fp32 planes; half_norm (B, Hp/2, Wp/2, 3) in T.

// No fused multiply-adds here (GCC contracts a * b + c by default): each product and sum rounds
// as PyTorch's separate ops do, so the YUV planes, and the census codes of them, are bit-identical.
template <typename T>
__attribute__((optimize("fp-contract=off"))) void prepare_pair(const float* left, const float* right, const int64_t* strides, int64_t B, int64_t H, int64_t W,
                  int64_t Hp, int64_t Wp, float mean, float std, T* full, float* half, float* yuv, T* half_norm) {
    const int64_t sb = strides[0], sc = strides[1], sh = strides[2], sw = strides[3];
    const int64_t h2 = Hp / 2, w2 = Wp / 2;
#pragma omp parallel for collapse(2) schedule(static)
    for (int64_t n = 0; n < 2 * B; ++n) {
        for (int64_t y = 0; y < h2; ++y) {
            const float* img = (n < B ? left : right) + (n % B) * sb;
            const float* rows[2] = {img + std::min(2 * y, H - 1) * sh, img + std::min(2 * y + 1, H - 1) * sh};
            T* out_rows[2] = {full + ((n * Hp + 2 * y) * Wp) * 3, full + ((n * Hp + 2 * y + 1) * Wp) * 3};
            float* half_row = half + (n * h2 + y) * w2 * 3;
            for (int64_t x = 0; x < Wp; ++x) {  // the full-resolution rows
                const int64_t xs = std::min(x, W - 1) * sw;
                for (int r = 0; r < 2; ++r)
                    for (int64_t c = 0; c < 3; ++c) store(out_rows[r], x * 3 + c, (rows[r][xs + c * sc] - mean) / std);
            }
            for (int64_t x = 0; x < w2; ++x) {  // 2 x 2 means: ((x00 + x01) + x10) + x11, / 4 (avg_pool2d)
                const int64_t x0 = std::min(2 * x, W - 1) * sw, x1 = std::min(2 * x + 1, W - 1) * sw;
                float rgb[3];
                for (int64_t c = 0; c < 3; ++c) {
                    const int64_t o = c * sc;
                    rgb[c] = (((rows[0][x0 + o] + rows[0][x1 + o]) + rows[1][x0 + o]) + rows[1][x1 + o]) / 4.0f;
                    half_row[x * 3 + c] = rgb[c];
                }
                // ops.color.rgb_to_yuv: y = (0.299 r + 0.587 g) + 0.114 b, u = 0.492 (b - y), v = 0.877 (r - y)
                const float luma = (0.299f * rgb[0] + 0.587f * rgb[1]) + 0.114f * rgb[2];
                float* planes = yuv + n * 3 * h2 * w2 + y * w2 + x;
                planes[0] = luma;
                planes[h2 * w2] = 0.492f * (rgb[2] - luma);
                planes[2 * h2 * w2] = 0.877f * (rgb[0] - luma);
                if (n < B)
                    for (int64_t c = 0; c < 3; ++c) store(half_norm, ((n * h2 + y) * w2 + x) * 3 + c, (rgb[c] - mean) / std);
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

// ---------------------------------------------------------------------------------------------
// conv3x3_winograd: a 3x3 convolution, stride 1, zero padding 1, of channels-last (N, H, W, Cin)
// fp32 into (N, H, W, Cout), by Winograd's minimal filtering F(m x m, 3 x 3) (Lavin & Gray,
// CVPR 2016), output tiles of m = 2 or 4: per tile, the (m + 2)^2 input patch transformed
// (V = B^T d B), (m + 2)^2 products of Cin x Cout matrices with the transformed weights (U = G g
// G^T, the caller's, as ((m + 2)^2, Cin, Cout)), and the output transform (A^T M A): 16 Cin Cout
// multiply-adds per 4 outputs (m = 2) or 36 per 16 (m = 4) where the direct convolution does 9
// per output. The products run over a block of 12 / (Cout / 8) tiles of one tile row, each
// weight register shared by the block's tiles (12 sums in registers); the block's V and M stay
// in L1. Cin a multiple of 8, Cout 8, 16, 24, 32 or 48. m = 2's transforms add and subtract
// only (G's halves are in U): a few 1e-7 of the output's scale from the direct sum; m = 4's
// multiply by 2, 4, 5 and 8: about 1e-6.

// B^T of F(m x m, 3 x 3) on m + 2 values (one row or column of a patch, a register of channels).
template <int kTile>
inline void winograd_input_1d(const v8f* d, v8f* v) {
    if constexpr (kTile == 2) {
        v[0] = d[0] - d[2], v[1] = d[1] + d[2], v[2] = d[2] - d[1], v[3] = d[1] - d[3];
    } else {
        v[0] = 4.0f * d[0] - 5.0f * d[2] + d[4];
        v[1] = -4.0f * (d[1] + d[2]) + d[3] + d[4];
        v[2] = 4.0f * (d[1] - d[2]) - d[3] + d[4];
        v[3] = 2.0f * (d[3] - d[1]) - d[2] + d[4];
        v[4] = 2.0f * (d[1] - d[3]) - d[2] + d[4];
        v[5] = 4.0f * d[1] - 5.0f * d[3] + d[5];
    }
}

// A^T of F(m x m, 3 x 3): m + 2 transformed values to m outputs.
template <int kTile>
inline void winograd_output_1d(const v8f* m, v8f* y) {
    if constexpr (kTile == 2) {
        y[0] = m[0] + m[1] + m[2], y[1] = m[1] - m[2] - m[3];
    } else {
        y[0] = m[0] + m[1] + m[2] + m[3] + m[4];
        y[1] = m[1] - m[2] + 2.0f * (m[3] - m[4]);
        y[2] = m[1] + m[2] + 4.0f * (m[3] + m[4]);
        y[3] = m[1] - m[2] + 8.0f * (m[3] - m[4]) + m[5];
    }
}

// The block's input columns m t0 - 1 .. m (t0 + nt) + 1, vertically transformed (B^T on the m + 2
// rows), at R + (col (m + 2) + i) Cin; then each tile's horizontal transform (B on its m + 2
// columns) into V ((m + 2)^2, kNT, Cin); tiles nt .. kNT - 1 (past the row's end) zero.
template <int kTile, int kNT>
inline void winograd_input(const float* const* rows, int64_t W, int64_t Cin, int64_t t0, int64_t nt, float* R,
                           float* V) {
    constexpr int kA = kTile + 2;
    for (int64_t col = 0; col < kTile * nt + 2; ++col) {
        const int64_t x = kTile * t0 - 1 + col;
        float* rc = R + col * kA * Cin;
        if (x < 0 || x >= W) {
            std::fill(rc, rc + kA * Cin, 0.0f);
            continue;
        }
        for (int64_t c = 0; c < Cin; c += 8) {
            v8f d[kA], v[kA];
            for (int i = 0; i < kA; ++i) d[i] = load8(rows[i] + x * Cin + c);
            winograd_input_1d<kTile>(d, v);
            for (int i = 0; i < kA; ++i) store8(rc + i * Cin + c, v[i]);
        }
    }
    for (int64_t t = 0; t < kNT; ++t) {
        if (t >= nt) {
            for (int pos = 0; pos < kA * kA; ++pos) std::fill_n(V + (pos * kNT + t) * Cin, Cin, 0.0f);
            continue;
        }
        for (int i = 0; i < kA; ++i)
            for (int64_t c = 0; c < Cin; c += 8) {
                v8f d[kA], v[kA];
                for (int j = 0; j < kA; ++j) d[j] = load8(R + ((kTile * t + j) * kA + i) * Cin + c);
                winograd_input_1d<kTile>(d, v);
                for (int j = 0; j < kA; ++j) store8(V + ((kA * i + j) * kNT + t) * Cin + c, v[j]);
            }
    }
}

// One position's product: M (kNT, Cout) = V (kNT, Cin) x U (Cin, Cout), kNT x kNO sums in registers.
template <int kNO, int kNT>
inline void winograd_products(const float* vp, const float* up, int64_t Cin, int64_t Cout, float* mp) {
    v8f acc[kNT][kNO];
#pragma GCC unroll 12
    for (int t = 0; t < kNT; ++t)
#pragma GCC unroll 6
        for (int k = 0; k < kNO; ++k) acc[t][k] = v8f{};
    for (int64_t c = 0; c < Cin; ++c) {
        v8f w[kNO];
#pragma GCC unroll 6
        for (int k = 0; k < kNO; ++k) w[k] = load8(up + c * Cout + 8 * k);
#pragma GCC unroll 12
        for (int t = 0; t < kNT; ++t) {
            const float v = vp[t * Cin + c];  // a broadcast from memory (a vector + float would add 0 first)
#pragma GCC unroll 6
            for (int k = 0; k < kNO; ++k) acc[t][k] += w[k] * v;
        }
    }
#pragma GCC unroll 12
    for (int t = 0; t < kNT; ++t)
#pragma GCC unroll 6
        for (int k = 0; k < kNO; ++k) store8(mp + t * Cout + 8 * k, acc[t][k]);
}

template <int kTile, int kNO>
void winograd_tile_row(const float* in, int64_t H, int64_t W, int64_t Cin, int64_t Cout, const float* U,
                       const float* bias, bool relu, int64_t n, int64_t ty, const float* zero, float* R, float* V,
                       float* M, float* out) {
    constexpr int kNT = 12 / kNO, kA = kTile + 2;
    const float* rows[kA];  // input rows m ty - 1 .. m ty + m; the zero row outside the image
    for (int i = 0; i < kA; ++i) {
        const int64_t y = kTile * ty - 1 + i;
        rows[i] = y >= 0 && y < H ? in + (n * H + y) * W * Cin : zero;
    }
    const int64_t tiles = (W + kTile - 1) / kTile;
    for (int64_t t0 = 0; t0 < tiles; t0 += kNT) {
        const int64_t nt = std::min<int64_t>(kNT, tiles - t0);
        winograd_input<kTile, kNT>(rows, W, Cin, t0, nt, R, V);
        for (int pos = 0; pos < kA * kA; ++pos)
            winograd_products<kNO, kNT>(V + pos * kNT * Cin, U + pos * Cin * Cout, Cin, Cout, M + pos * kNT * Cout);
        for (int64_t t = 0; t < nt; ++t) {  // A^T M A, + bias, ReLU
            const int64_t x = kTile * (t0 + t);
            for (int k = 0; k < kNO; ++k) {
                v8f s[kTile][kA];  // A^T down each column of M
                for (int j = 0; j < kA; ++j) {
                    v8f m[kA], y[kTile];
                    for (int i = 0; i < kA; ++i) m[i] = load8(M + ((kA * i + j) * kNT + t) * Cout + 8 * k);
                    winograd_output_1d<kTile>(m, y);
                    for (int a = 0; a < kTile; ++a) s[a][j] = y[a];
                }
                const v8f b = bias ? load8(bias + 8 * k) : v8f{};
                for (int a = 0; a < kTile && kTile * ty + a < H; ++a) {
                    v8f o[kTile];
                    winograd_output_1d<kTile>(s[a], o);
                    float* orow = out + ((n * H + kTile * ty + a) * W + x) * Cout + 8 * k;
                    for (int e = 0; e < kTile && x + e < W; ++e) {
                        const v8f v = o[e] + b;
                        store8(orow + e * Cout, relu ? (v > v8f{} ? v : v8f{}) : v);
                    }
                }
            }
        }
    }
}

// f(std::integral_constant<int, Cout / 8>{}) for the output blocks the register-blocked kernels
// take: Cout / 8 one of 1, 2, 3, 4, 6 (the callers check).
template <typename F>
inline void by_output_blocks(int64_t Cout, F&& f) {
    switch (Cout / 8) {
        case 1: return f(std::integral_constant<int, 1>{});
        case 2: return f(std::integral_constant<int, 2>{});
        case 3: return f(std::integral_constant<int, 3>{});
        case 4: return f(std::integral_constant<int, 4>{});
        default: return f(std::integral_constant<int, 6>{});
    }
}

void conv3x3_winograd(const float* in, int64_t N, int64_t H, int64_t W, int64_t Cin, int64_t Cout, const float* U,
                      const float* bias, bool relu, int64_t tile, float* out) {
    const int64_t tile_rows = (H + tile - 1) / tile, alpha = tile + 2;
#pragma omp parallel
    {
        std::vector<float> R((tile * 12 + 2) * alpha * Cin), V(alpha * alpha * 12 * Cin), M(alpha * alpha * 12 * Cout),
            zero(W * Cin, 0.0f);
#pragma omp for collapse(2) schedule(static)
        for (int64_t n = 0; n < N; ++n)
            for (int64_t ty = 0; ty < tile_rows; ++ty)
                by_output_blocks(Cout, [&](auto blocks) {
                    constexpr int kNO = decltype(blocks)::value;
                    const auto row = tile == 4 ? winograd_tile_row<4, kNO> : winograd_tile_row<2, kNO>;
                    row(in, H, W, Cin, Cout, U, bias, relu, n, ty, zero.data(), R.data(), V.data(), M.data(), out);
                });
    }
}

// ---------------------------------------------------------------------------------------------
// conv2x2_affine: a 2x2 convolution with stride 2 (no padding) of relu?(scale x + shift), the
// per-sample, per-channel affine map (a GroupNorm's, group_norm_affine) applied as the input is
// read: the normalised input is never written. x channels-last (N, H, W, Cin) fp32, scale and
// shift (N, Cin), weight_t (4 Cin, Cout) with row (2 dy + dx) Cin + c, out (N, H/2, W/2, Cout).
// Per block of 12 / (Cout / 8) output pixels of a row, their 4 Cin mapped inputs go into an L1
// tile, then a register-blocked product (12 sums). Cin and Cout multiples of 8, Cout / 8 one of
// 1, 2, 3, 4, 6.
template <int kNO>
void conv2x2_affine_row(const float* x, int64_t H, int64_t W, int64_t Cin, const float* a, const float* b,
                        bool relu, const float* weight_t, const float* bias, int64_t Cout, int64_t n, int64_t oy,
                        float* tile, float* out) {
    constexpr int kNP = 12 / kNO;
    const int64_t Wo = W / 2, K = 4 * Cin;
    for (int64_t ox0 = 0; ox0 < Wo; ox0 += kNP) {
        const int64_t np = std::min<int64_t>(kNP, Wo - ox0);
        for (int p = 0; p < kNP; ++p) {  // past the row's end: its last pixel again (not stored)
            const int64_t ox = ox0 + std::min<int64_t>(p, np - 1);
            for (int tap = 0; tap < 4; ++tap) {
                const float* src = x + ((n * H + 2 * oy + tap / 2) * W + 2 * ox + tap % 2) * Cin;
                float* dst = tile + p * K + tap * Cin;
                for (int64_t c = 0; c < Cin; c += 8) {
                    v8f v = load8(src + c) * load8(a + c) + load8(b + c);
                    if (relu) v = v > v8f{} ? v : v8f{};
                    store8(dst + c, v);
                }
            }
        }
        v8f acc[kNP][kNO];
        for (int p = 0; p < kNP; ++p)
            for (int k = 0; k < kNO; ++k) acc[p][k] = bias ? load8(bias + 8 * k) : v8f{};
        for (int64_t j = 0; j < K; ++j) {
            v8f w[kNO];
#pragma GCC unroll 6
            for (int k = 0; k < kNO; ++k) w[k] = load8(weight_t + j * Cout + 8 * k);
#pragma GCC unroll 12
            for (int p = 0; p < kNP; ++p) {
                const float v = tile[p * K + j];
#pragma GCC unroll 6
                for (int k = 0; k < kNO; ++k) acc[p][k] += w[k] * v;
            }
        }
        for (int p = 0; p < np; ++p)
            for (int k = 0; k < kNO; ++k) store8(out + ((n * (H / 2) + oy) * Wo + ox0 + p) * Cout + 8 * k, acc[p][k]);
    }
}

void conv2x2_affine(const float* x, int64_t N, int64_t H, int64_t W, int64_t Cin, const float* scale,
                    const float* shift, bool relu, const float* weight_t, const float* bias, int64_t Cout, float* out) {
#pragma omp parallel
    {
        std::vector<float> tile(12 * 4 * Cin);
#pragma omp for collapse(2) schedule(static)
        for (int64_t n = 0; n < N; ++n)
            for (int64_t oy = 0; oy < H / 2; ++oy) {
                const float *a = scale + n * Cin, *b = shift + n * Cin;
                by_output_blocks(Cout, [&](auto blocks) {
                    conv2x2_affine_row<decltype(blocks)::value>(x, H, W, Cin, a, b, relu, weight_t, bias, Cout, n, oy,
                                                                tile.data(), out);
                });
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

}  // namespace

extern "C" {

int mscv_abi_version() { return 7; }

void mscv_group_norm_act_f32(float* x, const float* residual, int64_t N, int64_t P, int64_t C, int64_t G,
                             const float* gamma, const float* beta, float eps, int relu) {
    group_norm_act(x, residual, N, P, C, G, gamma, beta, eps, relu != 0);
}

void mscv_group_norm_affine_f32(const float* x, int64_t N, int64_t P, int64_t C, int64_t G, const float* gamma,
                                const float* beta, float eps, float* scale, float* shift) {
    group_norm_affine(x, N, P, C, G, gamma, beta, eps, scale, shift);
}

// Cin and Cout multiples of 8, Cout / 8 one of 1, 2, 3, 4, 6; weight_t (4 Cin, Cout) as conv2x2_affine says.
void mscv_conv2x2_affine(const float* x, int64_t N, int64_t H, int64_t W, int64_t Cin, const float* scale,
                         const float* shift, int relu, const float* weight_t, const float* bias, int64_t Cout,
                         float* out) {
    conv2x2_affine(x, N, H, W, Cin, scale, shift, relu != 0, weight_t, bias, Cout, out);
}

void mscv_group_norm_act_bf16(uint16_t* x, const uint16_t* residual, int64_t N, int64_t P, int64_t C, int64_t G,
                              const float* gamma, const float* beta, float eps, int relu) {
    group_norm_act(x, residual, N, P, C, G, gamma, beta, eps, relu != 0);
}

void mscv_census_ad_planar_f32(const float* yl, const float* ul, const float* vl, const float* yr, const float* ur,
                               const float* vr, int64_t B, int64_t h, int64_t w, int64_t D, float* out, int64_t Hb,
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

void mscv_census_ad_planar_bf16(const float* yl, const float* ul, const float* vl, const float* yr, const float* ur,
                                const float* vr, int64_t B, int64_t h, int64_t w, int64_t D, uint16_t* out, int64_t Hb,
                                int64_t Wb) {
    census_ad_planar(yl, ul, vl, yr, ur, vr, B, h, w, D, out, Hb, Wb);
}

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

void mscv_box_mix(const float* quarter, int64_t B, int64_t h, int64_t w, int64_t D, const int64_t* radii,
                  const float* gains, int64_t n, float* coarse) {
    box_mix(quarter, B, h, w, D, radii, gains, n, coarse);
}

void mscv_guided_mix(const float* quarter, const float* guide, int64_t B, int64_t h, int64_t w, int64_t D,
                     const int64_t* radii, const float* gains, int64_t n, float eps, float* coarse) {
    guided_mix(quarter, guide, B, h, w, D, radii, gains, n, eps, coarse);
}

void mscv_right_softargmin(const float* logits, int64_t B, int64_t H, int64_t W, int64_t h, int64_t w, int64_t D,
                           float* right) {
    right_softargmin(logits, B, H, W, h, w, D, right);
}

void mscv_lr_verdicts(const float* left, const float* right, int64_t B, int64_t H, int64_t W, int64_t h, int64_t w,
                      float threshold, int64_t Hf, int64_t Wf, uint8_t* consistent) {
    lr_verdicts(left, right, B, H, W, h, w, threshold, Hf, Wf, consistent);
}

void mscv_cat_channels(const void* const* parts, const int64_t* channels, int64_t n, int64_t pixels,
                       int64_t element_size, void* out) {
    if (element_size == 2) cat_channels(parts, channels, n, pixels, static_cast<uint16_t*>(out));
    else cat_channels(parts, channels, n, pixels, static_cast<float*>(out));
}

void mscv_correlation_f32(const float* left, const float* right, int64_t B, int64_t H, int64_t W, int64_t C,
                          int64_t D, float* out) {
    correlation(left, right, B, H, W, C, D, out);
}

// O a multiple of 8, weight_t (D, O); H and W even.
void mscv_correlation_head(const float* left, const float* right, int64_t B, int64_t H, int64_t W, int64_t C,
                           int64_t D, const float* weight_t, const float* bias, int64_t O, float a, float* mixed,
                           float* proj, float* quarter) {
    correlation_head(left, right, B, H, W, C, D, weight_t, bias, O, a, mixed, proj, quarter);
}

void mscv_correlation_bf16(const uint16_t* left, const uint16_t* right, int64_t B, int64_t H, int64_t W, int64_t C,
                           int64_t D, uint16_t* out) {
    correlation(left, right, B, H, W, C, D, out);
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

void mscv_prepare_pair_f32(const float* left, const float* right, const int64_t* strides, int64_t B, int64_t H,
                           int64_t W, int64_t Hp, int64_t Wp, float mean, float std, float* full, float* half,
                           float* yuv, float* half_norm) {
    prepare_pair(left, right, strides, B, H, W, Hp, Wp, mean, std, full, half, yuv, half_norm);
}

void mscv_prepare_pair_bf16(const float* left, const float* right, const int64_t* strides, int64_t B, int64_t H,
                            int64_t W, int64_t Hp, int64_t Wp, float mean, float std, uint16_t* full, float* half,
                            float* yuv, uint16_t* half_norm) {
    prepare_pair(left, right, strides, B, H, W, Hp, Wp, mean, std, full, half, yuv, half_norm);
}

// Cin a multiple of 8, Cout 8, 16, 24, 32 or 48; tile 2 (U (16, Cin, Cout)) or 4 (U (36, Cin, Cout)).
void mscv_conv3x3_winograd(const float* in, int64_t N, int64_t H, int64_t W, int64_t Cin, int64_t Cout,
                           const float* U, const float* bias, int relu, int64_t tile, float* out) {
    conv3x3_winograd(in, N, H, W, Cin, Cout, U, bias, relu != 0, tile, out);
}

}  // extern "C"
