// 1D correlation volume (ops.correlation): out[b, y, x, d] = mean_c L[b, y, x, c] R[b, y, max(x - d, 0), c],
// channels-last in and out. Per row, the right features are laid out by channel with the row
// reversed and padded by its first column, so the partners of x for d0..d0+15 are 16
// consecutive floats: a broadcast-multiply-add per channel and 16 disparities.

#include "vec.h"

namespace {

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

}  // namespace

extern "C" {

void mscv_correlation_f32(const float* left, const float* right, int64_t B, int64_t H, int64_t W, int64_t C,
                          int64_t D, float* out) {
    correlation(left, right, B, H, W, C, D, out);
}

void mscv_correlation_bf16(const uint16_t* left, const uint16_t* right, int64_t B, int64_t H, int64_t W, int64_t C,
                           int64_t D, uint16_t* out) {
    correlation(left, right, B, H, W, C, D, out);
}

// O a multiple of 8, weight_t (D, O); H and W even.
void mscv_correlation_head(const float* left, const float* right, int64_t B, int64_t H, int64_t W, int64_t C,
                           int64_t D, const float* weight_t, const float* bias, int64_t O, float a, float* mixed,
                           float* proj, float* quarter) {
    correlation_head(left, right, B, H, W, C, D, weight_t, bias, O, a, mixed, proj, quarter);
}

}  // extern "C"
