// GroupNorm (+ residual) (+ ReLU) and GroupNorm's affine map: torch.ops.mscv.group_norm_act and
// group_norm_affine.

#include "vec.h"

namespace {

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

}  // namespace

extern "C" {

void mscv_group_norm_act_f32(float* x, const float* residual, int64_t N, int64_t P, int64_t C, int64_t G,
                             const float* gamma, const float* beta, float eps, int relu) {
    group_norm_act(x, residual, N, P, C, G, gamma, beta, eps, relu != 0);
}

void mscv_group_norm_act_bf16(uint16_t* x, const uint16_t* residual, int64_t N, int64_t P, int64_t C, int64_t G,
                              const float* gamma, const float* beta, float eps, int relu) {
    group_norm_act(x, residual, N, P, C, G, gamma, beta, eps, relu != 0);
}

void mscv_group_norm_affine_f32(const float* x, int64_t N, int64_t P, int64_t C, int64_t G, const float* gamma,
                                const float* beta, float eps, float* scale, float* shift) {
    group_norm_affine(x, N, P, C, G, gamma, beta, eps, scale, shift);
}

}  // extern "C"
