// The network's input preparation in one pass over the pair (MSCVNet._prepare_inputs): replicate
// padding of each (B, 3, H, W) image (any strides) to (Hp, Wp), the normalised full-resolution
// input (x - mean) / std of both views, their 2 x 2 means, the means' BT.601 YUV planes and the
// normalised left means. The same arithmetic, in the same order, as the PyTorch path.
//
// Outputs (channels-last unless said): full (2B, Hp, Wp, 3) in T, views left then right;
// half (2B, Hp/2, Wp/2, 3) fp32; yuv (2B, 3, Hp/2, Wp/2) fp32 planes; half_norm (B, Hp/2, Wp/2, 3) in T.

#include "vec.h"

namespace {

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

}  // namespace

extern "C" {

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

}  // extern "C"
