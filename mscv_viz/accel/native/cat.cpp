// torch.cat along channels of channels-last tensors: per pixel, each part's channels in turn.
// (PyTorch's cat takes ~4x a plain copy here for this layout.)

#include "vec.h"

namespace {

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

}  // namespace

extern "C" {

void mscv_cat_channels(const void* const* parts, const int64_t* channels, int64_t n, int64_t pixels,
                       int64_t element_size, void* out) {
    if (element_size == 2) cat_channels(parts, channels, n, pixels, static_cast<uint16_t*>(out));
    else cat_channels(parts, channels, n, pixels, static_cast<float*>(out));
}

}  // extern "C"
